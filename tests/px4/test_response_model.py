"""The `px4` plant (vehicle/mock/response.py) on simulated time: the identified figures hold."""

from __future__ import annotations

import numpy as np
import pytest

from vosc_mission.vehicle.mock import flight, px4, response

DT = 0.01  # s


def step(resp: response.Px4Response, cmd: list[float], seconds: float) -> np.ndarray:
    """(N, 3) NED velocity flown from rest under a constant command (m/s)."""
    p, v, out = np.zeros(3), np.zeros(3), []
    for _ in range(int(round(seconds / DT))):
        p, v, _ = resp(p, v, np.asarray(cmd, float), DT)
        out.append(v)
    return np.array(out)


def test_horizontal_step_is_delayed_then_lags_like_px4_sitl() -> None:
    v = step(response.Px4Response(), [2.0, 0.0, 0.0], 6.0)
    dead = int(round(response.HORIZONTAL.dead_time / DT)) - 1  # samples ending before it
    assert np.all(v[:dead, 0] == 0.0)  # nothing before the dead time
    ratio_5s = v[int(5.0 / DT) - 1, 0] / 2.0
    assert 0.78 <= ratio_5s <= 0.95  # PX4 SITL: 0.82-0.96 (docs/px4-response.md)
    assert v[:, 0].max() <= 2.0  # no overshoot on a velocity-only step


def test_vertical_is_faster_than_horizontal_and_accelerations_are_bounded() -> None:
    up = step(response.Px4Response(), [0.0, 0.0, -1.0], 3.0)
    assert -up[int(1.5 / DT), 2] >= 0.8  # PX4 SITL: t90 0.8-1.9 s
    fast = step(response.Px4Response(), [12.0, 0.0, 0.0], 2.0)
    accel = np.diff(fast[:, 0]) / DT
    assert accel.max() <= response.GRAVITY * np.tan(np.radians(response.TILT_MAX_DEG)) + 1e-6


def test_mock_takeoff_waits_for_spool_up_with_the_px4_plant() -> None:
    m = flight.FlightModel(position=np.zeros(3), params=px4.Params({"MIS_TAKEOFF_ALT": 5.0}),
                           plant=response.Px4Response(), takeoff_delay=response.TAKEOFF_DELAY)
    assert m.arm(0.0)[0] == flight.ACCEPTED
    assert m.takeoff(0.0, float("nan"), 0.0)[0] == flight.ACCEPTED
    t, lift = 0.0, None
    while t < 20.0 and m.mode == px4.TAKEOFF:
        t += DT
        m.step(t, DT)
        if lift is None and -m.position[2] > 0.1:
            lift = t
    assert lift == pytest.approx(response.TAKEOFF_DELAY + 0.3, abs=0.3)  # PX4 SITL: 4.4-4.5 s
    assert m.mode == px4.HOLD and -m.position[2] == pytest.approx(5.0, abs=0.2)
    assert t < 12.0  # PX4 SITL: 90 % of 5 m after 8.9 s


def test_px4_plant_is_the_default_and_ideal_stays_selectable() -> None:
    from vosc_mission.vehicle.mock.config import build_parser, config_from_args

    def plant(*args: str) -> str:
        return config_from_args(build_parser().parse_args(list(args))).plant

    assert plant() == "px4"
    assert plant("--plant", "ideal") == plant("--plant", "point") == "ideal"
    names = {s.name: s.default for s in px4.PARAM_SPECS}
    assert names["MPC_ACC_UP_MAX"] == 4.0 and names["MPC_ACC_DOWN_MAX"] == 3.0  # PX4 SITL's
    assert names["MPC_ACC_HOR_MAX"] == 5.0 and names["MPC_JERK_AUTO"] == 4.0
