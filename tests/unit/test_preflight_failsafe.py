"""preflight: what PX4 does when the companion dies or the link drops, and when it warns."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.unit.test_preflight import PX4_DEFAULTS, good_report, mission, with_params
from vosc_mission.mission import ObstacleSpec
from vosc_mission.preflight import FAILSAFE_PARAMS, assess, failsafe_actions


def with_obstacle():
    m = mission()
    obstacle = ObstacleSpec("o", np.array([5.0, 0.0, 2.0]), np.array([-1.0, 0.0, 0.0]), 1.0)
    return dataclasses.replace(m, obstacles=(obstacle,))


def finding(result, item):
    found = [f for f in result.findings if f.item == item]
    assert len(found) == 1, result.findings
    return found[0]


def test_px4_defaults_without_rc_return_home_and_warn_in_a_mission_with_obstacles() -> None:
    report = good_report()  # COM_OBL_RC_ACT 0 (Position mode), no RC
    fs = failsafe_actions(report)
    assert fs.offboard_loss_returns and fs.offboard_loss.startswith("Return")
    assert fs.offboard_loss_after_s == 1.0 and fs.return_alt_m == 30.0
    result = assess(report, with_obstacle())
    f = finding(result, "COM_OBL_RC_ACT")
    assert f.level == "warn"
    assert "30 m" in f.message and "straight line" in f.message
    assert "COM_OBL_RC_ACT to 5 (Hold) or 4 (Land)" in f.message
    assert result.ready  # a warning, not a refusal


def test_return_in_a_mission_without_obstacles_is_only_said() -> None:
    f = finding(assess(good_report(), mission()), "COM_OBL_RC_ACT")
    assert f.level == "info" and "Return" in f.message


def test_without_a_mission_the_action_is_said() -> None:
    assert finding(assess(good_report()), "COM_OBL_RC_ACT").level == "info"


@pytest.mark.parametrize(("value", "action"), [(4, "Land"), (5, "Hold")])
def test_hold_or_land_does_not_warn(value: int, action: str) -> None:
    f = finding(assess(with_params(COM_OBL_RC_ACT=value), with_obstacle()), "COM_OBL_RC_ACT")
    assert f.level == "info" and action in f.message


def test_position_mode_with_rc_is_not_a_return() -> None:
    report = dataclasses.replace(with_params(COM_OBL_RC_ACT=0), rc_available=True)
    assert not failsafe_actions(report).offboard_loss_returns
    assert finding(assess(report, with_obstacle()), "COM_OBL_RC_ACT").level == "info"


def test_explicit_return_warns_even_with_rc() -> None:
    report = dataclasses.replace(with_params(COM_OBL_RC_ACT=3), rc_available=True)
    assert finding(assess(report, with_obstacle()), "COM_OBL_RC_ACT").level == "warn"


@pytest.mark.parametrize("value", [6, 7])
def test_terminate_or_disarm_always_warns(value: int) -> None:
    f = finding(assess(with_params(COM_OBL_RC_ACT=value)), "COM_OBL_RC_ACT")
    assert f.level == "warn" and "falls" in f.message


def test_link_loss_return_warns_with_obstacles() -> None:
    result = assess(with_params(NAV_DLL_ACT=2), with_obstacle())
    f = finding(result, "NAV_DLL_ACT")
    assert f.level == "warn" and "after 10 s" in f.message and "NAV_DLL_ACT to 1 (Hold)" in f.message


def test_link_loss_disabled_is_said() -> None:
    f = finding(assess(good_report(), with_obstacle()), "NAV_DLL_ACT")
    assert f.level == "info" and "nothing" in f.message


@pytest.mark.parametrize("name", FAILSAFE_PARAMS)
def test_an_unreadable_failsafe_param_only_warns(name: str) -> None:
    # another firmware may not have it (PX4 1.13 and older: COM_OBL_ACT)
    report = good_report(params={**PX4_DEFAULTS, name: None}, errors={name: "NOT_FOUND"})
    result = assess(report, with_obstacle())
    assert result.ready
    assert any(f.item == name and f.level == "warn" and "NOT_FOUND" in f.message
               for f in result.findings)
