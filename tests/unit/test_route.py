"""Route following: the windowed progress search stays on its leg (hairpins, out-and-back,
loops), waypoint times, the speed plan and the waypoint passage bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core.bspline import GlobalTrajectory
from vosc_mission.core.route import (
    FOLLOW_REACH,
    SpeedPlan,
    WaypointPassage,
    global_tracker,
    waypoint_times,
)
from vosc_mission.core.types import VehicleLimits

LIM = VehicleLimits(max_speed=3.0, max_accel=3.0, body_radius=0.3, sensing_range=10.0)


def tracker(route, cruise=3.0):
    route = np.asarray(route, float)
    return global_tracker(GlobalTrajectory.through_waypoints(route, cruise, LIM.max_accel),
                          cruise, LIM)


HAIRPIN = [[0, 0, 5], [20, 0, 5], [20, 1, 5], [0, 1, 5]]


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 0.2), st.floats(0.0, 0.05), st.integers(0, 2**31))
def test_hairpin_progress_stays_on_its_leg(offset, noise, seed):
    """Flown along the hairpin's trajectory (its legs 0.5-1 m apart), pushed up to 0.2 m
    toward the other leg, with noise: progress stays with the vehicle (within 0.5 s of the
    trajectory time it is flying) on both legs, through the turn, and never goes back."""
    rng = np.random.default_rng(seed)
    tr = tracker(HAIRPIN)
    prev = 0.0
    for k, t in enumerate(np.arange(0.0, tr.duration, 0.02)):
        p, v = tr.state(t)
        n = np.array([-v[1], v[0], 0.0]) / max(float(np.hypot(v[0], v[1])), 1e-9)
        q = p + offset * n + rng.normal(0.0, noise, 3) * [1, 1, 0]  # n: toward the other leg
        tr.progress = max(tr.progress, tr.nearest(q, 0.02 * k))
        assert tr.progress >= prev
        assert abs(tr.progress - t) < 0.5, (t, tr.progress, q)
        prev = tr.progress


def test_out_and_back_start_is_located_at_the_start_not_at_the_end():
    tr = tracker([[0, 0, 5], [40, 0, 5], [0, 0, 5]])
    for q in ([0, 0, 5], [0.01, 0.0, 5], [0.05, 0.02, 4.9], [-0.3, 0.0, 5]):
        assert tr.nearest(np.asarray(q, float), 0.0) < 0.5
        tr._t_prev = None  # a fresh first call each time
    # turning at the far end: progress crosses the cusp onto the return leg
    tr = tracker([[0, 0, 5], [40, 0, 5], [0, 0, 5]])
    tr.progress, t = tr.nearest(np.array([0.0, 0, 5]), 0.0), 0.0
    for x in list(np.arange(0.0, 39.8, 0.05)) + list(np.arange(39.8, 30.0, -0.05)):
        t += 0.02
        tr.progress = max(tr.progress, tr.nearest(np.array([x, 0.0, 5.0]), t))
    s_end = tr.arc[-1]
    assert tr.arc_at(tr.progress) == pytest.approx(s_end - 30.0 + 0.2, abs=0.5)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 60.0), st.floats(0.0, 3.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))
def test_follow_stays_in_its_stretch_and_is_the_nearest_there_on_a_line(s0, reach, y, z):
    tr = tracker([[0, 0, 0], [60, 0, 0]])
    lo = tr.follow(np.array([s0, 0.0, 0.0]), 0.0, np.inf, anchored=True)
    q = np.array([s0 + reach * 0.7, y, z])
    t = tr.follow(q, lo, reach)
    assert t >= lo
    ds = tr.arc_at(t) - tr.arc_at(lo)
    assert ds <= reach + float(np.max(np.diff(tr.arc))) + 1e-9
    # one dip on a straight line: the nearest point of the stretch (to a sample's length)
    hi = tr.times[min(np.searchsorted(tr.arc, tr.arc_at(lo) + reach), len(tr.times) - 1)]
    ts = np.linspace(lo, hi, 400)
    d = [np.linalg.norm(tr.state(x)[0] - q) for x in ts]
    assert np.linalg.norm(tr.state(t)[0] - q) <= min(d) + 1e-6


def test_reach_grows_with_the_time_since_the_last_call():
    tr = tracker([[0, 0, 0], [60, 0, 0]])
    tr.progress = tr.nearest(np.zeros(3), 0.0)
    assert tr.arc_at(tr.nearest(np.array([10.0, 0, 0]), 0.02)) == pytest.approx(
        FOLLOW_REACH + LIM.max_speed * 0.02, abs=0.1)
    assert tr.arc_at(tr.nearest(np.array([10.0, 0, 0]), 4.0)) == pytest.approx(10.0, abs=0.01)


def test_waypoint_times_follow_the_route_order():
    route = np.array([[0, 0, 5], [10, 10, 5], [20, 0, 5], [10, -10, 5], [0, 0, 5],
                      [-10, 10, 5], [-20, 0, 5], [-10, -10, 5], [0, 0, 5]], float)
    tr = tracker(route)
    times = waypoint_times(tr, route)
    assert times[0] == 0.0 and times[-1] == tr.duration
    assert np.all(np.diff(times) > 0.5)
    for t, q in zip(times, route, strict=True):
        assert np.linalg.norm(tr.state(t)[0] - q) < 1e-2


def test_speed_plan_brakes_for_slower_legs_holds_and_the_goal():
    plan = SpeedPlan(np.array([0.0, 10.0, 20.0]), np.array([3.0, 1.0, 3.0]), 3.0, 3.0)
    assert plan.cap(0.0) == pytest.approx(3.0)
    assert plan.cap(9.5) == pytest.approx(np.sqrt(1.0 + 3.0 * 0.5))
    assert plan.cap(12.0) == pytest.approx(1.0)
    assert plan.cap(19.0) == pytest.approx(1.0)  # still the slow leg
    fast = SpeedPlan(np.array([0.0, 10.0, 20.0]), np.array([3.0, 3.0, 3.0]), 3.0, 3.0)
    assert fast.cap(19.0) == pytest.approx(np.sqrt(3.0))  # braking for the goal
    assert plan.cap(9.5, hold_at=1) == pytest.approx(np.sqrt(3.0 * 0.5))
    assert plan.cap(10.0, hold_at=1) == 0.0
    assert plan.cap(20.0) == 0.0


def test_passage_in_order_out_and_back():
    route = np.array([[0, 0, 0], [40, 0, 0], [0, 0, 0]], float)
    wp = WaypointPassage(route, np.array([0.0, 40.0, 80.0]), np.array([1.0, 1.0, 0.3]))
    wp.update(0.0, route[0], 0.0)
    assert wp.status == ["passed", "not_reached", "not_reached"]  # the goal is not yet
    wp.update(10.0, np.array([39.5, 0.0, 0.0]), 39.5)
    assert wp.status[1] == "passed" and wp.t_passed[1] == 10.0
    wp.update(15.0, np.array([20.0, 0.0, 0.0]), 60.0)
    assert not wp.goal_reached
    wp.update(20.0, np.array([0.1, 0.0, 0.0]), 79.9)
    assert wp.goal_reached and [r["t_s"] for r in wp.records()] == [0.0, 10.0, 20.0]


def test_passage_missed_keeps_the_closest_distance():
    route = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0]], float)
    wp = WaypointPassage(route, np.array([0.0, 10.0, 20.0]), np.array([0.5, 0.5, 0.3]))
    for x in np.arange(0.0, 20.01, 0.1):
        wp.update(x, np.array([x, 0.0 if abs(x - 10) > 3 else 1.2, 0.0]), x)
    r = wp.records()
    assert r[1]["status"] == "missed" and r[1]["closest_m"] == pytest.approx(1.2)
    assert r[1]["t_s"] is None and r[1]["closest_t_s"] == pytest.approx(10.0)
    assert r[2]["status"] == "passed"


def test_a_settled_arrival_passes_the_goal_only_after_the_other_waypoints():
    """The service's arrival rule (a settled hover within 1 m, core.goal) is wider than the
    goal's 0.3 m radius: when it fires, the goal is passed then, as the summary says."""
    route = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0]], float)
    wp = WaypointPassage(route, np.array([0.0, 10.0, 20.0]), np.array([0.5, 0.5, 0.3]))
    wp.update(0.0, route[0], 0.0)
    wp.arrive(1.0)  # waypoint 1 not settled yet: the goal cannot be passed
    assert wp.status == ["passed", "not_reached", "not_reached"]
    wp.update(5.0, np.array([10.0, 0.2, 0.0]), 10.0)
    wp.update(9.0, np.array([19.6, 0.0, 0.0]), 19.6)  # 0.4 m off: outside the goal radius
    assert not wp.goal_reached
    wp.arrive(10.5)
    assert wp.goal_reached and [r["t_s"] for r in wp.records()] == [0.0, 5.0, 10.5]
    wp.arrive(12.0)  # idempotent
    assert wp.records()[2]["t_s"] == 10.5
