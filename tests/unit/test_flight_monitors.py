"""Pure helpers of the service: closest approach, arrival, feed-forward, virtual obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from vosc_mission.core.clearance import ClearanceMonitor
from vosc_mission.core.feedforward import AccelFeedforward, FeedforwardParams
from vosc_mission.core.goal import GoalMonitor, GoalRule
from vosc_mission.core.types import Obstacles
from vosc_mission.core.world import World
from vosc_mission.service.virtual import VirtualObstacles, merge


def obs(ids, pos, radius, cov=None) -> Obstacles:
    p = np.asarray(pos, float).reshape(-1, 3)
    return Obstacles(tuple(ids), p, np.zeros_like(p), np.asarray(radius, float), cov)


def test_clearance_keeps_the_closest_approach_and_the_first_contact() -> None:
    mon = ClearanceMonitor(body_radius=0.3)
    mon.update(0.0, np.zeros(3), obs(["a", "b"], [[5, 0, 0], [0, 3, 0]], [1.0, 1.0]), "virtual")
    mon.update(1.0, np.array([3.0, 0, 0]), obs(["a"], [[4.5, 0, 0]], [1.0]), "virtual")
    assert mon.closest["a"].clearance_m == pytest.approx(0.2) and mon.closest["a"].t_s == 1.0
    assert mon.first_contact is None
    mon.update(2.0, np.array([4.0, 0, 0]), obs(["a"], [[4.5, 0, 0]], [1.0]), "track")
    assert mon.first_contact == ("a", 2.0, pytest.approx(-0.8))
    s = mon.summary()
    assert s["contact"] is True and s["closest_obstacle"] == "a"
    assert s["min_clearance_m"] == pytest.approx(-0.8)
    assert s["closest_approach"]["b"]["clearance_m"] == pytest.approx(1.7)


def test_arrival_needs_the_route_flown() -> None:
    mon = GoalMonitor(np.zeros(3), GoalRule(tolerance=0.3))
    assert not mon.update(0.0, np.zeros(3), np.zeros(3), route_flown=False)
    assert mon.update(0.1, np.zeros(3), np.zeros(3), route_flown=True)
    assert mon.how == "tolerance"


def test_a_settled_hover_off_the_goal_arrives_after_the_settle_time() -> None:
    rule = GoalRule(tolerance=0.3, settle_radius=1.0, settle_speed=0.5, settle_time=1.5)
    mon = GoalMonitor(np.zeros(3), rule)
    off = np.array([0.45, 0.0, 0.0])  # SIH's hover wanders 0.3-0.5 m
    slow = np.array([0.1, 0.0, 0.0])
    assert not mon.update(0.0, off, slow, True)
    assert not mon.update(1.0, off, np.array([0.9, 0, 0]), True)  # fast: restarts the clock
    assert not mon.update(1.1, off, slow, True)
    assert not mon.update(2.5, off, slow, True)
    assert mon.update(2.6, off, slow, True) and mon.how == "settled"


def test_feedforward_sends_the_ramp_and_integrates_a_steady_deficit() -> None:
    ff = AccelFeedforward(FeedforwardParams(integral_gain=1.0, integral_max=2.0, max_accel=5.0))
    dt = 0.02
    assert np.allclose(ff(np.zeros(3), np.zeros(3), dt), 0.0)
    a = ff(np.array([0.06, 0, 0]), np.zeros(3), dt)  # a 3 m/s^2 ramp
    assert a[0] == pytest.approx(3.0 + 0.06 * dt, rel=1e-6)
    for _ in range(500):  # 10 s flying 0.5 m/s short of a steady command
        a = ff(np.array([4.0, 0, 0]), np.array([3.5, 0, 0]), dt)
    assert a[0] == pytest.approx(2.0)  # the integral's bound
    for _ in range(200):
        a = ff(np.array([4.0, 0, 0]), np.array([4.02, 0, 0]), dt)  # inside the deadband
    assert a[0] == pytest.approx(2.0)


def test_feedforward_is_bounded_by_max_accel() -> None:
    ff = AccelFeedforward(FeedforwardParams(max_accel=3.0))
    ff(np.zeros(3), np.zeros(3), 0.02)
    a = ff(np.array([5.0, 0, 0]), np.zeros(3), 0.02)
    assert np.linalg.norm(a) == pytest.approx(3.0)


def test_virtual_obstacles_move_on_the_mission_clock_and_are_logged(tmp_path) -> None:
    world = World.free(("v",), [[10.0, 0, 0]], [[-1.0, 0, 0]], [1.0])
    vo = VirtualObstacles(world, tmp_path / "virtual_obstacles.csv")
    at = vo.at(2.0)
    assert at.position.tolist() == [[8.0, 0.0, 0.0]]
    vo.close()
    lines = (tmp_path / "virtual_obstacles.csv").read_text().splitlines()
    assert lines == ["t,id,x,y,z,radius", "2.0000,v,8.0000,0.0000,0.0000,1.0000"]


def test_merge_keeps_both_and_fills_a_missing_covariance_with_zeros() -> None:
    a = obs(["t"], [[1, 2, 3]], [0.5], cov=np.eye(3)[None] * 0.01)
    b = obs(["v"], [[4, 5, 6]], [1.0])
    m = merge(a, b)
    assert m.ids == ("t", "v") and m.covariance.shape == (2, 3, 3)
    assert np.allclose(m.covariance[1], 0.0) and np.allclose(m.covariance[0], np.eye(3) * 0.01)
    assert merge(Obstacles.empty(), b) is b


def test_feedforward_unwinds_fast_once_the_vehicle_flies_past_the_command() -> None:
    ff = AccelFeedforward(FeedforwardParams(integral_gain=1.0, integral_max=2.0, unwind=5.0))
    dt = 0.02
    for _ in range(100):  # 2 s at 0.5 m/s short: the integral winds up
        ff(np.array([3.0, 0, 0]), np.array([2.5, 0, 0]), dt)
    wound = ff(np.array([3.0, 0, 0]), np.array([2.5, 0, 0]), dt)[0]
    assert wound == pytest.approx(1.01, abs=1e-6)  # 101 steps of 0.5 m/s * 0.02 s
    for k in range(40):  # now 0.5 m/s past the command: 5x faster down, stops at zero
        a = ff(np.array([3.0, 0, 0]), np.array([3.5, 0, 0]), dt)[0]
        if k == 9:
            assert a == pytest.approx(1.01 - 10 * 5.0 * 0.5 * dt, abs=1e-6)
    # 21 steps unwind it to exactly zero, then 19 more integrate the overshoot at the normal gain
    assert a == pytest.approx(-19 * 1.0 * 0.5 * dt, abs=1e-9)


def test_feedforward_never_pushes_along_the_velocity_near_the_speed_limit() -> None:
    ff = AccelFeedforward(FeedforwardParams(speed_limit=2.0, guard=0.95))
    dt = 0.02
    for _ in range(200):  # lagging at 1.5 m/s: the integral winds up along +x
        ff(np.array([2.0, 0, 0]), np.array([1.5, 0, 0]), dt)
    a = ff(np.array([2.0, 0.0, 0]), np.array([1.96, 0.0, 0]), dt)  # 98 % of the limit
    assert a[0] <= 0.0
    a = ff(np.array([2.0, 0.3, 0]), np.array([1.96, 0.0, 0]), dt)
    assert a[0] <= 1e-12 and a[1] > 0.0  # sideways is still free


def test_feedforward_does_not_wind_up_while_the_vehicle_is_held_back() -> None:
    """A vehicle held still (on the floor) under a 2 m/s command: the error (2 m/s) is
    beyond the window, so the integral stays at zero and nothing is pushed once it is
    free; back within the window it integrates again."""
    ff = AccelFeedforward(FeedforwardParams(integral_gain=1.0, integral_max=2.0, window=1.0))
    dt, cmd = 0.02, np.array([2.0, 0.0, 0.0])
    ff(cmd, np.zeros(3), dt)
    for _ in range(90):  # 1.8 s stalled
        a = ff(cmd, np.zeros(3), dt)
    assert np.allclose(a, 0.0) and np.allclose(ff.state.integral, 0.0)
    for _ in range(10):
        a = ff(cmd, np.array([1.5, 0.0, 0.0]), dt)
    assert a[0] == pytest.approx(10 * 0.5 * dt)
    # an error beyond the window that opposes the integral still unwinds it
    ff(cmd, np.array([3.2, 0.0, 0.0]), dt)
    assert ff.state.integral[0] < 10 * 0.5 * dt


def test_feedforward_pulls_back_above_the_speed_limit() -> None:
    """Flown 0.3 m/s over a 2 m/s limit: a deceleration of over_gain x 0.3 m/s against
    the velocity, whatever the command asks."""
    ff = AccelFeedforward(FeedforwardParams(speed_limit=2.0, over_gain=3.0))
    dt = 0.02
    ff(np.array([2.0, 0.0, 0.0]), np.array([2.3, 0.0, 0.0]), dt)
    a = ff(np.array([2.0, 0.0, 0.0]), np.array([2.3, 0.0, 0.0]), dt)
    # the pull back plus the integral of the two steps' -0.3 m/s error
    assert a[0] == pytest.approx(-0.9 - 2 * 0.3 * dt, abs=1e-9) and np.allclose(a[1:], 0.0)
    ff = AccelFeedforward(FeedforwardParams(speed_limit=2.0, over_gain=3.0))
    flown, cmd = np.array([0.0, 1.6, 1.6]), np.array([0.0, 1.4, 1.4])  # 2.26 m/s flown
    ff(cmd, flown, dt)
    a = ff(cmd, flown, dt)
    along = float(a @ flown) / float(np.linalg.norm(flown))
    assert along <= -3.0 * (np.linalg.norm(flown) - 2.0) + 1e-9
