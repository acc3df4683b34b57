"""PX4's limits as the planner flies them: the box, the fitted cruise, the ground start."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from vosc_mission.core.types import VehicleLimits
from vosc_mission.envelope import Envelope, box_speed, fit_mission, into_box, lift_ground_start
from vosc_mission.mission import Mission

PX4 = Envelope.from_params({"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0,
                            "MPC_Z_VEL_MAX_DN": 1.5, "MPC_TILTMAX_AIR": 45.0})


def mission(route, max_speed=8.66, max_accel=5.0) -> Mission:
    return Mission(name="t", frame="local_enu",
                   vehicle=VehicleLimits(max_speed, max_accel, 0.3, 15.0),
                   route=np.asarray(route, float), source="t.yaml")


vec = st.lists(st.floats(-20, 20, allow_nan=False), min_size=3, max_size=3).map(np.array)


@given(v=vec)
def test_into_box_keeps_direction_and_every_bound(v: np.ndarray) -> None:
    out = into_box(v, PX4)
    assert math.hypot(out[0], out[1]) <= 12.0 + 1e-9
    assert -1.5 - 1e-9 <= out[2] <= 3.0 + 1e-9
    assert np.linalg.norm(out) <= np.linalg.norm(v) + 1e-12
    if np.linalg.norm(out) > 1e-9:  # same direction: parallel, same sense
        assert np.allclose(np.cross(out, v), 0.0, atol=1e-6) and float(out @ v) > 0


def test_experiment_1_climb_is_capped_by_mpc_z_vel_max_up() -> None:
    m = mission([[0, 0, 0], [100, 100, 100]])
    fitted, notes = fit_mission(m, PX4)
    # along (1, 1, 1)/sqrt(3) the vertical part is 3 m/s at 3 sqrt(3) = 5.196 m/s
    assert math.isclose(fitted.planner.cruise_speed, 3.0 * math.sqrt(3.0), rel_tol=1e-6)
    assert fitted.vehicle.max_accel == 5.0  # 45 degrees of tilt allow 9.81 m/s^2
    params = [p for p, _ in notes]
    assert params == ["MPC_Z_VEL_MAX_UP"]
    assert "lowered from 8.66 to 5.20 m/s" in notes[0][1]


def test_a_descending_leg_is_capped_by_mpc_z_vel_max_dn() -> None:
    m = mission([[0, 0, 20], [10, 0, 10], [20, 0, 10]], max_speed=5.0, max_accel=3.0)
    fitted, notes = fit_mission(m, PX4)
    assert math.isclose(fitted.planner.cruise_speed, 1.5 * math.sqrt(2.0), rel_tol=1e-6)
    assert notes[0][0] == "MPC_Z_VEL_MAX_DN" and "leg 1" in notes[0][1]


def test_a_level_mission_within_the_limits_is_unchanged() -> None:
    m = mission([[0, 0, 10], [100, 0, 10]], max_speed=5.0, max_accel=3.0)
    fitted, notes = fit_mission(m, PX4)
    assert fitted is m and notes == []


@given(leg=vec)
def test_box_speed_is_the_speed_into_box_leaves(leg: np.ndarray) -> None:
    s = box_speed(leg, PX4, 8.0)
    if np.linalg.norm(leg) > 1e-9:
        assert math.isclose(s, float(np.linalg.norm(into_box(leg / np.linalg.norm(leg) * 8.0, PX4))),
                            rel_tol=1e-9, abs_tol=1e-12)


def test_ground_start_is_lifted_to_the_takeoff_height_only() -> None:
    m = mission([[0.5, 0.5, 0.1], [9.5, 9.5, 1.0]])
    lifted = lift_ground_start(m, 1.5)
    assert lifted.route[0].tolist() == [0.5, 0.5, 1.5]
    assert lifted.route[1].tolist() == [9.5, 9.5, 1.0]
    high = mission([[0, 0, 10], [10, 0, 10]])
    assert lift_ground_start(high, 1.5) is high


def test_unreadable_params_leave_the_axis_unbounded() -> None:
    env = Envelope.from_params({"MPC_XY_VEL_MAX": None, "MPC_Z_VEL_MAX_UP": float("nan")})
    assert env.horizontal_speed == math.inf and env.up_speed == math.inf
    assert into_box(np.array([30.0, 0.0, 9.0]), env).tolist() == [30.0, 0.0, 9.0]
