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


def test_a_level_mission_within_the_limits_keeps_its_cruise_and_gets_the_box() -> None:
    m = mission([[0, 0, 10], [100, 0, 10]], max_speed=5.0, max_accel=3.0)
    fitted, notes = fit_mission(m, PX4)
    assert notes == [] and fitted.planner == m.planner
    assert fitted.vehicle.max_accel == 3.0 and fitted.vehicle.max_speed == 5.0
    assert (fitted.vehicle.max_climb, fitted.vehicle.max_descent,
            fitted.vehicle.max_horizontal) == (PX4.up_speed, PX4.down_speed,
                                               PX4.horizontal_speed)
    assert fit_mission(fitted, PX4)[0] is fitted  # fitted once: unchanged after


def _head_on_decision(max_down: float, drift_down: float):
    """A 2 m sphere 10 m ahead closing at 3 m/s, the vehicle at 5 m/s drifting down."""
    from vosc_mission.core.types import Obstacles
    from vosc_mission.core.vosc import decide, decide_params

    obs = Obstacles(("o",), np.array([[10.0, 0.0, 0.0]]), np.array([[-3.0, 0.0, 0.0]]),
                    np.array([2.0]))
    v = np.array([5.0, 0.0, -drift_down])
    kp = decide_params(surprise=0.25, extra=0.4, z=0.0, horizon=10.0, sensing_range=15.0,
                       max_accel=5.0, latency=0.1, min_safe_speed=0.5, cruise=5.0,
                       sensing_limit=False, max_speed=5.0, buffer=0.3, spare=0.2,
                       commit=0.3, max_up=3.0, max_down=max_down)
    av, _, _ = decide(np.zeros(3), np.array([5.0, 0.0, 0.0]), v, obs, 1, 15.0, kp)
    return av


def test_the_decision_is_made_in_px4s_box_not_on_the_speed_sphere() -> None:
    """Without a box the dodge follows the downward drift; with PX4's descent at 1.5 m/s
    (half its climb) that dodge is flown too slowly to leave the cone, so the decision
    is tested as PX4 flies it and goes another way; every output lies in the box."""
    free = _head_on_decision(max_down=math.inf, drift_down=0.3)
    boxed = _head_on_decision(max_down=1.5, drift_down=0.3)
    assert free.velocity[2] < -1.5  # down, faster than PX4 would descend
    assert boxed.velocity[2] >= -1.5 - 1e-9 and boxed.velocity[2] <= 3.0 + 1e-9
    assert boxed.feasible
    assert not np.allclose(boxed.velocity, into_box(free.velocity, PX4))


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
