"""preflight.assess: known answers for each rule, and properties over limits."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vosc_mission.core.types import VehicleLimits
from vosc_mission.mission import Mission
from vosc_mission.preflight import (
    ADVISORY_HEALTH,
    FAILSAFE_PARAMS,
    MIN_CRUISE,
    OF_LOSS_MAX_S,
    OF_LOSS_MIN_S,
    PARAMS,
    REQUIRED_HEALTH,
    PreflightResult,
    VehicleReport,
    assess,
    format_report,
)

PX4_DEFAULTS = {
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_Z_VEL_MAX_UP": 3.0,
    "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_ACC_HOR": 3.0,
    "MPC_TILTMAX_AIR": 45.0,
    "COM_OF_LOSS_T": 1.0,
    "COM_RCL_EXCEPT": 4,
    "COM_OBL_RC_ACT": 0,
    "NAV_DLL_ACT": 0,
    "COM_DL_LOSS_T": 10,
    "RTL_RETURN_ALT": 30.0,
    "RTL_DESCEND_ALT": 10.0,
}


def good_report(**changes: object) -> VehicleReport:
    report = VehicleReport(
        firmware="1.15.2 (release)",
        health={flag: True for flag in REQUIRED_HEALTH + ADVISORY_HEALTH},
        flight_mode="HOLD",
        armed=False,
        rc_available=False,
        params=dict(PX4_DEFAULTS),
    )
    return dataclasses.replace(report, **changes)


def with_params(**values: float | int | None) -> VehicleReport:
    return good_report(params={**PX4_DEFAULTS, **values})


def mission(max_speed: float = 1.5, max_accel: float = 2.0, route=None) -> Mission:
    return Mission(
        name="t",
        frame="local_enu",
        vehicle=VehicleLimits(
            max_speed=max_speed, max_accel=max_accel, body_radius=0.3, sensing_range=10.0
        ),
        route=np.array(route if route is not None else [[0.0, 0.0, 2.0], [10.0, 0.0, 2.0]], float),
        source="t.yaml",
    )


def failing(result: PreflightResult) -> set[str]:
    return {f.item for f in result.findings if f.level == "fail"}


def test_px4_defaults_with_a_slow_mission_are_ready() -> None:
    result = assess(good_report(), mission(max_speed=1.5, max_accel=3.0))
    assert result.ready, result.reasons
    assert result.reasons == ()


def test_without_mission_only_the_vehicle_is_checked() -> None:
    assert assess(good_report()).ready
    # A mission-only limit missing is a warning, not a failure, without a mission.
    result = assess(with_params(MPC_ACC_HOR=None))
    assert result.ready
    assert any(f.item == "MPC_ACC_HOR" and f.level == "warn" for f in result.findings)


@pytest.mark.parametrize("flag", REQUIRED_HEALTH)
def test_each_required_health_flag_blocks(flag: str) -> None:
    health = {f: True for f in REQUIRED_HEALTH + ADVISORY_HEALTH}
    health[flag] = False
    result = assess(good_report(health=health))
    assert failing(result) == {flag}


@pytest.mark.parametrize("flag", ADVISORY_HEALTH)
def test_advisory_health_flags_only_warn(flag: str) -> None:
    health = {f: True for f in REQUIRED_HEALTH + ADVISORY_HEALTH}
    health[flag] = False
    result = assess(good_report(health=health))
    assert result.ready
    assert any(f.item == flag and f.level == "warn" for f in result.findings)


def test_no_health_report_blocks() -> None:
    result = assess(good_report(health={}, errors={"health": "no SYS_STATUS within 5 s"}))
    assert failing(result) == {"health"}
    assert "no SYS_STATUS within 5 s" in result.reasons[0]


def test_armed_vehicle_blocks_and_unknown_armed_blocks() -> None:
    assert failing(assess(good_report(armed=True))) == {"armed"}
    assert failing(assess(good_report(armed=None))) == {"armed"}


@pytest.mark.parametrize("bits", [0, 1, 2, 3, 8])
def test_rcl_except_without_offboard_bit_blocks_without_rc(bits: int) -> None:
    result = assess(with_params(COM_RCL_EXCEPT=bits))
    assert failing(result) == {"COM_RCL_EXCEPT"}
    assert f"set COM_RCL_EXCEPT to {bits | 4}" in result.reasons[0]


def test_rcl_except_without_offboard_bit_only_warns_with_rc() -> None:
    result = assess(dataclasses.replace(with_params(COM_RCL_EXCEPT=0), rc_available=True))
    assert result.ready
    assert any(f.item == "COM_RCL_EXCEPT" and f.level == "warn" for f in result.findings)


@pytest.mark.parametrize("bits", [4, 5, 6, 7, 12])
def test_rcl_except_with_offboard_bit_passes(bits: int) -> None:
    assert assess(with_params(COM_RCL_EXCEPT=bits)).ready


@pytest.mark.parametrize(
    ("loss", "ready"),
    [(0.0, False), (0.1, False), (OF_LOSS_MIN_S, True), (1.0, True), (OF_LOSS_MAX_S, True),
     (3.5, False), (60.0, False), (float("nan"), False), (-1.0, False)],
)  # fmt: skip
def test_offboard_loss_timeout_range(loss: float, ready: bool) -> None:
    result = assess(with_params(COM_OF_LOSS_T=loss))
    assert result.ready is ready
    if not ready:
        assert failing(result) == {"COM_OF_LOSS_T"}


@pytest.mark.parametrize(
    ("param", "speed"),
    [("MPC_XY_VEL_MAX", 12.5), ("MPC_Z_VEL_MAX_UP", 2.9), ("MPC_Z_VEL_MAX_DN", 1.6)],
)
def test_mission_speed_above_a_velocity_limit_is_flown_slower_not_refused(param: str, speed: float) -> None:
    limits = {"MPC_XY_VEL_MAX": 20.0, "MPC_Z_VEL_MAX_UP": 20.0, "MPC_Z_VEL_MAX_DN": 20.0}
    limits[param] = speed - 0.1
    result = assess(with_params(**limits), mission(max_speed=speed, max_accel=1.0))
    assert result.ready
    said = [f for f in result.findings if f.item == param]
    assert said and f"{speed - 0.1:g} m/s" in said[0].message


def test_a_climb_above_the_limit_says_what_the_route_gets() -> None:
    steep = mission(max_speed=8.0, max_accel=1.0, route=[[0, 0, 0], [10, 0, 10]])
    result = assess(with_params(MPC_Z_VEL_MAX_UP=3.0), steep)
    assert result.ready
    notes = [f.message for f in result.findings if f.item == "MPC_Z_VEL_MAX_UP"]
    # 45 degrees up at most 3 m/s vertical: 3 * sqrt(2) = 4.24 m/s along the leg
    assert any("climb capped at 3 m/s by MPC_Z_VEL_MAX_UP" in n and "4.24 m/s" in n for n in notes)


def test_a_route_px4_would_crawl_along_is_refused() -> None:
    vertical = mission(max_speed=5.0, max_accel=1.0, route=[[0, 0, 20], [0, 0.1, 0]])
    result = assess(with_params(MPC_Z_VEL_MAX_DN=0.1), vertical)
    assert not result.ready
    assert any("along leg 1" in r and "MPC_Z_VEL_MAX_DN" in r for r in result.reasons)


def test_mission_accel_above_mpc_acc_hor_is_flown_and_said() -> None:
    # MPC_ACC_HOR shapes PX4's own modes, not offboard: reported, not planned with
    result = assess(with_params(MPC_ACC_HOR=2.0), mission(max_speed=1.0, max_accel=2.5))
    assert result.ready
    assert any(f.item == "MPC_ACC_HOR" and "up to 2.5 m/s^2" in f.message for f in result.findings)


def test_mission_accel_above_the_tilt_limit_is_capped() -> None:
    # 20 degrees of tilt: 9.81 tan(20 deg) = 3.57 m/s^2 horizontally at most
    result = assess(with_params(MPC_TILTMAX_AIR=20.0), mission(max_speed=1.0, max_accel=5.0))
    assert result.ready
    assert any(f.item == "MPC_TILTMAX_AIR" and "capped at 3.57 m/s^2" in f.message
               for f in result.findings)


def test_speed_exactly_at_the_limit_passes() -> None:
    # PARAM_VALUE carries float32: 1.5 is exact, limits equal to the mission's are fine.
    result = assess(good_report(), mission(max_speed=1.5, max_accel=3.0))
    assert result.ready


@pytest.mark.parametrize("name", [n for n in PARAMS
                                  if n != "MPC_ACC_HOR" and n not in FAILSAFE_PARAMS])
def test_an_unreadable_param_blocks_a_mission(name: str) -> None:
    report = good_report(params={**PX4_DEFAULTS, name: None}, errors={name: "TIMEOUT"})
    result = assess(report, mission(max_speed=1.0, max_accel=1.0))
    assert failing(result) == {name}
    assert "TIMEOUT" in result.reasons[0]


def test_an_unreadable_mpc_acc_hor_only_warns() -> None:
    # it shapes PX4's own modes, not offboard flight
    report = good_report(params={**PX4_DEFAULTS, "MPC_ACC_HOR": None}, errors={"MPC_ACC_HOR": "TIMEOUT"})
    result = assess(report, mission(max_speed=1.0, max_accel=1.0))
    assert result.ready
    assert any(f.item == "MPC_ACC_HOR" and f.level == "warn" and "TIMEOUT" in f.message
               for f in result.findings)


def test_blind_distance_is_reported() -> None:
    result = assess(with_params(COM_OF_LOSS_T=2.0, MPC_Z_VEL_MAX_DN=3.0), mission(max_speed=3.0))
    blind = [f for f in result.findings if f.item == "COM_OF_LOSS_T"]
    assert len(blind) == 1 and "6.0 m" in blind[0].message
    assert blind[0].level == "warn"  # 6 m is more than two body radii


speeds = st.floats(0.1, 20.0, allow_nan=False)


@given(speed=speeds, xy=speeds, up=speeds, dn=speeds, acc=speeds, accel=speeds)
def test_ready_iff_px4_leaves_the_route_a_usable_speed(
    speed: float, xy: float, up: float, dn: float, acc: float, accel: float
) -> None:
    tilt = 10.0 + 3.0 * acc  # deg, 10.3-70
    report = with_params(
        MPC_XY_VEL_MAX=xy, MPC_Z_VEL_MAX_UP=up, MPC_Z_VEL_MAX_DN=dn, MPC_TILTMAX_AIR=tilt
    )
    result = assess(report, mission(max_speed=speed, max_accel=accel))
    # the test mission's route is level: only the horizontal bound matters along it; a
    # mission slow by its own choice is not PX4's doing and is not refused
    assert result.ready is (xy >= MIN_CRUISE or speed <= xy * (1.0 + 1e-9))  # ulps: equal
    capped = {f.item for f in result.findings if f.level == "info" and "capped" in f.message}
    assert ("MPC_TILTMAX_AIR" in capped) is (accel > 9.81 * math.tan(math.radians(tilt)) + 1e-9)


def test_format_report_lists_every_param_and_the_verdict() -> None:
    report = with_params(COM_RCL_EXCEPT=0)
    text = format_report(report, assess(report))
    for name in PARAMS:
        assert name in text
    for flag in REQUIRED_HEALTH:
        assert flag in text
    assert text.splitlines()[-1].startswith("NOT READY")
    assert "firmware: 1.15.2 (release)" in text
