"""VoscPlanner / BsplineFollower: contract, limits, progress-based tracking and short
closed-loop runs (point-mass plant + World) on the paper's experiment 1 and hard cases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vosc_mission.core.follower import BsplineFollower
from vosc_mission.core.guidance import approach_velocity, sensing_speed_limit
from vosc_mission.core.planner import VoscPlanner
from vosc_mission.core.plant import point_mass_step
from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits
from vosc_mission.core.world import World

DT = 0.02  # s, 50 Hz like the simulator

EXP1_ROUTE = np.array([[0.0, 0, 0], [100.0, 100, 100]])
EXP1_WORLD = World.free(
    ["dyn-1", "static-40", "static-70", "static-80"],
    [[10, 10, 20], [40, 40, 40], [70, 70, 70], [80, 80, 80]],
    [[1, 1, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]],
    [5.0, 7.0, 5.0, 7.0],
)


def fly(planner, world: World, limits: VehicleLimits, t_max: float):
    """Closed loop; returns (goal reached, min true clearance (m), time, decisions, path)."""
    p = np.array(planner.route[0], float)
    v = np.zeros(3)
    t = 0.0
    clearance = math.inf
    decisions: list[PlanDecision] = []
    path = [p.copy()]
    while t < t_max:
        truth = world.at(t)
        if len(truth):
            gap = np.linalg.norm(truth.position - p, axis=1) - truth.radius - limits.body_radius
            clearance = min(clearance, float(gap.min()))
        dec = planner.plan(t, p, v, truth.within(p, limits.sensing_range))
        decisions.append(dec)
        if dec.goal_reached:
            return True, clearance, t, decisions, np.array(path)
        p, v, _ = point_mass_step(p, v, dec.velocity, DT, limits.max_accel)
        path.append(p.copy())
        t += DT
    return False, clearance, t, decisions, np.array(path)


def check_limits(decisions, limits: VehicleLimits) -> None:
    prev = None
    for d in decisions:
        assert np.all(np.isfinite(d.velocity))
        assert np.linalg.norm(d.velocity) <= limits.max_speed + 1e-9
        if prev is not None:
            assert np.linalg.norm(d.velocity - prev) <= limits.max_accel * DT + 1e-9
        prev = d.velocity


def test_protocol_and_goal():
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [20.0, 0, 0]])
    for planner, name in ((VoscPlanner(route, lim, PlannerParams()), "vosc"),
                          (BsplineFollower(route, lim, PlannerParams()), "bspline")):
        assert planner.name == name
        d = planner.plan(0.0, np.zeros(3), np.zeros(3), Obstacles.empty())
        assert isinstance(d, PlanDecision) and d.mode == "track" and not d.goal_reached
        # flown there (19.9 m at 5 m/s takes 4 s): progress follows what can have been flown
        done = planner.plan(4.0, np.array([19.9, 0, 0]), np.zeros(3), Obstacles.empty())
        assert done.goal_reached and done.mode == "done"
        # holds the goal: a slow settle onto it (gain x 0.1 m), not a stop 0.1 m short
        assert np.linalg.norm(done.velocity) <= PlannerParams().approach.gain * 0.1 + 1e-9
        assert done.velocity[0] > 0.0 and np.allclose(done.velocity[1:], 0.0)


def test_bad_route_and_bad_state():
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    with pytest.raises(ValueError, match="route"):
        VoscPlanner(np.array([[0.0, 0.0]]), lim, PlannerParams())
    with pytest.raises(ValueError, match="route"):
        VoscPlanner(np.array([[0.0, 0, 0], [np.nan, 0, 0]]), lim, PlannerParams())
    pl = VoscPlanner(np.array([[0.0, 0, 0], [20.0, 0, 0]]), lim, PlannerParams())
    d = pl.plan(0.0, np.array([np.nan, 0, 0]), np.zeros(3), Obstacles.empty())
    assert d.mode == "brake" and np.all(np.isfinite(d.velocity))


def test_progress_based_reference_does_not_chase_the_clock():
    """Held at the start for 30 s, the vehicle is still asked to follow the route from the
    start at cruise speed, not to rush to where a clock-driven reference would be."""
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [60.0, 0, 0]])
    pl = VoscPlanner(route, lim, PlannerParams(cruise_speed=3.0))
    for k in range(1500):  # 30 s, never moves
        d = pl.plan(k * DT, np.zeros(3), np.zeros(3), Obstacles.empty())
    assert d.detail["progress"] < 1.0  # s along the trajectory
    assert np.linalg.norm(d.velocity) <= 3.0 + 1e-9
    assert d.velocity[0] > 0 and abs(d.velocity[1]) < 1e-6
    # a late first call (service started mid-mission) behaves the same
    pl2 = VoscPlanner(route, lim, PlannerParams(cruise_speed=3.0))
    d2 = pl2.plan(1000.0, np.zeros(3), np.zeros(3), Obstacles.empty())
    assert np.linalg.norm(d2.velocity) <= lim.max_accel * 0.02 + 1e-9  # ramps from rest


def test_follower_reaches_goal_and_ignores_obstacles():
    lim = VehicleLimits(5.0, 5.0, 0.0, 15.0)
    ok, clearance, _, decisions, _ = fly(BsplineFollower(EXP1_ROUTE, lim, PlannerParams()),
                                         EXP1_WORLD, lim, 60.0)
    assert ok
    assert clearance < 0.0  # the baseline flies through the static obstacles
    check_limits(decisions, lim)


def test_exp1_closed_loop_reaches_goal_without_contact():
    """Experiment 1 with the mission's margin (R_eff = r + 1.3 m); cruise 5 m/s (see
    docs/planner.md: at the full 8.66 m/s a 15 m sensing range is shorter than the
    braking distance in front of the static spheres on the route)."""
    lim = VehicleLimits(8.66, 5.0, 0.0, 15.0)
    pl = VoscPlanner(EXP1_ROUTE, lim, PlannerParams(margin=1.3, cruise_speed=5.0))
    ok, clearance, t, decisions, _ = fly(pl, EXP1_WORLD, lim, 80.0)
    assert ok and clearance > 0.0
    assert t < 60.0
    check_limits(decisions, lim)
    modes = {d.mode for d in decisions}
    assert "avoid" in modes
    details = [d.detail for d in decisions if "t_guidance" in d.detail]
    # a replan is guided by a threat: outside it (time > 0) and met within the horizon
    assert details and all(0.0 < x["t_guidance"] <= pl.params.horizon for x in details)
    assert all(math.isfinite(v) for d in decisions for v in d.detail.values())


@pytest.mark.parametrize("case", ["head-on", "crossing", "overtaking", "from-above",
                                  "static-on-route", "converging"])
def test_hard_cases_without_contact(case):
    lim = VehicleLimits(4.0, 5.0, 0.2, 12.0)
    route = np.array([[0.0, 0, 5], [50.0, 0, 5]])
    worlds = {
        "head-on": ([[40, 0, 5]], [[-2, 0, 0]], [1.0]),
        "crossing": ([[20, -15, 5]], [[0, 2.5, 0]], [1.0]),
        "overtaking": ([[8, 0, 5]], [[1.0, 0, 0]], [1.0]),
        "from-above": ([[22, 0, 20]], [[0, 0, -2.5]], [1.5]),
        "static-on-route": ([[25, 0, 5]], [[0, 0, 0]], [3.0]),
        "converging": ([[30, 8, 5], [30, -8, 5], [35, 0, 13]],
                       [[-1, -1.2, 0], [-1, 1.2, 0], [-1, 0, -1.2]], [1.0, 1.0, 1.0]),
    }
    pos, vel, rad = worlds[case]
    world = World.free([f"o{i}" for i in range(len(pos))], pos, vel, rad)
    ok, clearance, t, decisions, _ = fly(VoscPlanner(route, lim, PlannerParams()), world,
                                         lim, 60.0)
    assert ok, f"{case}: goal not reached in {t:.1f} s"
    assert clearance > 0.0, f"{case}: contact (clearance {clearance:.2f} m)"
    check_limits(decisions, lim)


def test_algorithm1_insertion_point_geometry():
    """Every accepted local replan puts its insertion point at k R~ (pushed out by the
    passing-time slack) from the obstacle centre predicted (constant velocity) at the time
    the local spline passes it."""
    lim = VehicleLimits(4.0, 5.0, 0.2, 12.0)
    params = PlannerParams()
    route = np.array([[0.0, 0, 5], [50.0, 0, 5]])
    worlds = [
        World.free(["o0"], [[22, 0, 20]], [[0, 0, -2.5]], [1.5]),  # from above
        World.free(["o0"], [[25, 0, 5]], [[0, 0, 0]], [3.0]),  # static on the route
        World.free(["o0"], [[20, -15, 5]], [[0, 2.5, 0]], [1.0]),  # crossing
        World.free(["o0"], [[8, 0, 5]], [[1.0, 0, 0]], [1.0]),  # overtaking
    ]
    checked = 0
    rounds = 0.0
    for world in worlds:
        pl = VoscPlanner(route, lim, params)
        ok, clearance, _, decisions, path = fly(pl, world, lim, 60.0)
        assert ok and clearance > 0.0
        for i, d in enumerate(decisions):
            if not d.replanned:
                continue
            t = i * DT
            truth = world.at(t)
            j = int(np.argmin(np.linalg.norm(truth.position - path[i], axis=1)))
            speed = float(np.linalg.norm(truth.velocity[j]))
            r_inf = (truth.radius[j] + lim.body_radius + params.margin
                     + PlannerParams().avoid.surprise * speed)
            t_pass = d.detail["t_insertion"]
            centre = truth.position[j] + truth.velocity[j] * t_pass
            q = np.array([d.detail[f"insertion_{c}"] for c in "xyz"])
            side = (q - centre) / np.linalg.norm(q - centre)
            # k R~, plus what the obstacle covers across the side between the two estimates
            # of the passing time (closest approach under v*, the spline's own)
            slack = abs(t_pass - d.detail["t_closest"])
            expected = params.expansion * r_inf + abs(truth.velocity[j] @ side) * slack
            assert np.linalg.norm(q - centre) == pytest.approx(expected, rel=1e-6)
            assert 0.0 < d.detail["t_guidance"] <= params.horizon  # a threat, outside it
            assert d.detail["local_min_gap"] >= 0.0
            rounds += d.detail["pass_rounds"]
            checked += 1
    assert checked >= 2  # the scenarios do trigger accepted replans
    assert rounds > checked  # the passing time was refined at least once


def test_overtaking_replan_passes_the_obstacle_when_predicted():
    """Overtaking a slower obstacle: the local spline reaches the insertion point (half its
    duration) when the obstacle was predicted there, and is then k R~ from its centre. The
    closest approach under v* alone comes too early: the spline is slower than v*, the
    obstacle farther ahead by then, and the rejoin leg cut in before it was passed."""
    lim = VehicleLimits(5.0, 5.0, 0.3, 15.0)
    params = PlannerParams()
    route = np.array([[0.0, 0, 10], [100.0, 0, 10]])
    world = World.free(["slow"], [[30, 0, 10]], [[2.0, 0, 0]], [2.0])
    pl = VoscPlanner(route, lim, params)
    ok, clearance, _, decisions, path = fly(pl, world, lim, 60.0)
    assert ok and clearance > 0.0
    accepted = [(i, d) for i, d in enumerate(decisions) if d.replanned]
    assert accepted
    r_inf_min = 2.0 + lim.body_radius + params.margin + params.avoid.surprise * 2.0
    for i, d in accepted:
        t_pass, duration = d.detail["t_insertion"], d.detail["local_duration"]
        assert abs(0.5 * duration - t_pass) <= params.replan.pass_tolerance
        assert t_pass > d.detail["t_closest"]  # the spline is slower than v*
        centre = world.at(i * DT + t_pass).position[0]
        q = np.array([d.detail[f"insertion_{c}"] for c in "xyz"])
        assert np.linalg.norm(q - centre) >= params.expansion * r_inf_min - 1e-9


def test_passing_time_rounds_stop_for_an_obstacle_overtaking_us():
    """An obstacle faster than the vehicle coming from behind has no passing-time fixed
    point (each later time puts it farther ahead and the spline grows longer): the rounds
    stop at once and the paper's closest-approach plan is flown, no contact."""
    lim = VehicleLimits(5.0, 5.0, 0.3, 15.0)
    route = np.array([[0.0, 0, 10], [100.0, 0, 10]])
    world = World.free(["fast"], [[-40, 0, 10]], [[10.0, 0, 0]], [2.0])
    pl = VoscPlanner(route, lim, PlannerParams())
    ok, clearance, _, decisions, _ = fly(pl, world, lim, 60.0)
    assert ok and clearance > 0.0
    accepted = [d for d in decisions if d.replanned]
    assert accepted
    for d in accepted:
        assert d.detail["pass_rounds"] == 1.0
        assert d.detail["t_insertion"] == d.detail["t_closest"]


@pytest.mark.parametrize("bad", ["nan-position", "inf-velocity", "negative-radius",
                                 "nan-covariance", "on-top", "many-coincident"])
def test_hostile_obstacle_batches_give_finite_commands(bad):
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    pl = VoscPlanner(np.array([[0.0, 0, 0], [50.0, 0, 0]]), lim, PlannerParams())
    p, v = np.array([5.0, 0, 0]), np.array([3.0, 0, 0])
    pos = np.array([[10.0, 0.5, 0], [12.0, -1, 0.5]])
    vel = np.array([[-1.0, 0, 0], [0, 0.5, 0]])
    rad = np.array([1.0, 1.0])
    cov = None
    if bad == "nan-position":
        pos[0, 1] = np.nan
    elif bad == "inf-velocity":
        vel[1, 0] = np.inf
    elif bad == "negative-radius":
        rad[0] = -3.0
    elif bad == "nan-covariance":
        cov = np.full((2, 3, 3), np.nan)
    elif bad == "on-top":
        pos[0] = p
    elif bad == "many-coincident":
        pos = np.repeat(pos[:1], 300, axis=0)
        vel = np.repeat(vel[:1], 300, axis=0)
        rad = np.repeat(rad[:1], 300)
    ob = Obstacles(tuple(f"o{i}" for i in range(len(pos))), pos, vel, rad, cov)
    for k in range(5):
        d = pl.plan(0.02 * k, p, v, ob)
        assert np.all(np.isfinite(d.velocity)), bad
        assert np.linalg.norm(d.velocity) <= lim.max_speed + 1e-9
        assert all(math.isfinite(x) for x in d.detail.values())


def test_single_waypoint_route_holds_position_and_still_avoids():
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    pl = VoscPlanner(np.array([[0.0, 0, 5]]), lim, PlannerParams())
    world = World.free(["o0"], [[12, 0, 5]], [[-2.0, 0, 0]], [0.5])  # comes straight at it
    p, v, t = np.array([0.5, 0, 5]), np.zeros(3), 0.0
    closest = math.inf
    pushed = 0.0  # m, farthest from the hover point after it was reached
    for _ in range(750):
        truth = world.at(t)
        closest = min(closest, float(np.linalg.norm(truth.position[0] - p)) - 0.5 - 0.2)
        d = pl.plan(t, p, v, truth.within(p, lim.sensing_range))
        assert np.all(np.isfinite(d.velocity))
        if d.goal_reached:
            pushed = max(pushed, float(np.linalg.norm(p - pl.goal)))
        p, v, _ = point_mass_step(p, v, d.velocity, DT, lim.max_accel)
        t += DT
    assert closest > 0.0
    # the obstacle pushed it off the hover point (by more than the goal tolerance) and it
    # flew back once the obstacle had passed (t = 15 s, the obstacle 18 m past it)
    assert pushed > 2 * PlannerParams().goal_tolerance
    assert np.linalg.norm(p - pl.goal) < 0.05 and np.linalg.norm(v) < 0.05


@pytest.mark.parametrize("accel", [5.0, 8.66, 20.0])
@pytest.mark.parametrize("cls", [VoscPlanner, BsplineFollower])
def test_settles_on_the_goal_with_a_tight_tolerance(cls, accel):
    """Tracking a trajectory that ends at rest used to stall 0.5 a lead^2 short of the goal
    (0.22 m at 5 m/s^2, 0.38 m at 8.66 m/s^2: the feed-forward read 0.3 s ahead is zero
    and so is the correction): the final approach settles on it to 2 cm."""
    lim = VehicleLimits(8.66, accel, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [30.0, 10, 5], [40.0, -5, 5]])
    pl = cls(route, lim, PlannerParams(goal_tolerance=0.02))
    ok, _, t, decisions, path = fly(pl, World.free([], np.zeros((0, 3)), np.zeros((0, 3)),
                                                   np.zeros(0)), lim, 40.0)
    assert ok, f"stopped {np.linalg.norm(path[-1] - route[-1]):.3f} m from the goal"
    assert t < pl.trajectory.duration + 3.0  # the settle is short
    check_limits(decisions, lim)


def test_flies_back_to_the_goal_after_being_pushed_off():
    """At the goal (done) and displaced 4 m (a gust, an avoidance): it flies straight back,
    within the limits, and settles there; `done` stays latched."""
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [20.0, 0, 0]])
    for cls in (VoscPlanner, BsplineFollower):
        pl = cls(route, lim, PlannerParams())
        assert pl.plan(0.0, np.array([19.9, 0, 0]), np.zeros(3), Obstacles.empty()).goal_reached
        p, v, t = np.array([18.0, 3.0, -2.0]), np.zeros(3), 0.02
        decisions = []
        for _ in range(400):
            d = pl.plan(t, p, v, Obstacles.empty())
            assert d.goal_reached and d.mode == "done"
            decisions.append(d)
            p, v, _ = point_mass_step(p, v, d.velocity, DT, lim.max_accel)
            t += DT
        assert np.linalg.norm(p - pl.goal) < 0.02, cls.name
        first = decisions[5].velocity
        assert first @ (pl.goal - np.array([18.0, 3.0, -2.0])) > 0.0  # heads back at once
        check_limits(decisions, lim)


@given(goal=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
       pos=st.lists(st.floats(-50, 50), min_size=3, max_size=3),
       speed=st.floats(0.1, 20.0), accel=st.floats(0.1, 20.0))
def test_approach_velocity_points_at_the_goal_within_the_caps(goal, pos, speed, accel):
    g, p = np.array(goal), np.array(pos)
    v = approach_velocity(g, p, speed, accel, PlannerParams().approach.gain)
    d = float(np.linalg.norm(g - p))
    expected = min(speed, PlannerParams().approach.gain * d, math.sqrt(accel * d)) if d >= 1e-9 else 0.0
    assert np.linalg.norm(v) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    if d > 1e-6:
        assert np.allclose(np.cross(v, g - p), 0.0, atol=1e-6 * d * max(expected, 1.0))
        assert v @ (g - p) >= 0.0


@given(rng=st.floats(0.1, 100.0), radius=st.floats(0.0, 120.0), accel=st.floats(0.1, 20.0),
       latency=st.floats(0.0, 0.5))
def test_sensing_speed_limit_stops_on_the_free_distance(rng, radius, accel, latency):
    """Known answer: reaction + braking distance from v_safe = sensing_range - radius."""
    v = sensing_speed_limit(rng, radius, accel, latency)
    d_free = rng - radius
    if d_free <= 0.0:
        assert v == 0.0
    else:
        assert v > 0.0
        assert v * latency + v * v / (2.0 * accel) == pytest.approx(d_free, rel=1e-9)


def _side_row_world(on_route: bool) -> World:
    """Spheres r = 6 m every 10 m along y = 13 m (always one in the 15 m range, also
    while the vehicle passes 5 m over or under the route, never in the way), plus
    optionally one on the route at x = 150 m."""
    pos = [[x, 13.0, 0.0] for x in np.arange(0.0, 221.0, 10.0)]
    if on_route:
        pos.append([150.0, 0.0, 0.0])
    n = len(pos)
    return World.free([f"o{i}" for i in range(n)], pos, np.zeros((n, 3)), [6.0] * n)


def test_sensing_limited_speed_caps_cruise_and_stops_before_a_late_obstacle():
    """The planner never cruises faster than it can stop before an obstacle as large as the
    largest one sensed, first seen at the edge of the range: here
    v = sqrt((a L)^2 + 2 a (15 - 6.3)) - a L = 7.95 m/s instead of the 15 m/s cruise; the
    sphere on the route (first seen 8.7 m ahead of its inflated surface) is cleared. Without
    the rule the vehicle flies through it."""
    lim = VehicleLimits(15.0, 4.0, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [220.0, 0, 0]])
    params = PlannerParams()
    r_inf = 6.0 + lim.body_radius + params.margin
    al = lim.max_accel * params.avoid.latency
    expected = math.sqrt(al * al + 2 * lim.max_accel * (lim.sensing_range - r_inf)) - al
    pl = VoscPlanner(route, lim, params)
    ok, clearance, _, decisions, path = fly(pl, _side_row_world(True), lim, 120.0)
    assert ok and clearance > 0.0
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / DT
    assert expected * 0.95 < speed.max() <= expected + 1e-6
    assert min(d.detail["v_safe"] for d in decisions if "v_safe" in d.detail) == (
        pytest.approx(expected, rel=1e-9))
    check_limits(decisions, lim)
    uncapped = dataclasses.replace(params, avoid=dataclasses.replace(params.avoid,
                                                                      sensing_limit=False))
    ok, clearance, _, _, path = fly(VoscPlanner(route, lim, uncapped), _side_row_world(True),
                                    lim, 120.0)
    assert clearance < 0.0  # at cruise speed the late obstacle cannot be avoided


def test_safe_speed_without_obstacles_and_with_a_huge_one():
    lim = VehicleLimits(15.0, 4.0, 0.2, 15.0)
    pl = VoscPlanner(np.array([[0.0, 0, 0], [100.0, 0, 0]]), lim, PlannerParams())
    free = sensing_speed_limit(15.0, 0.2 + 0.1, 4.0, 0.1)
    assert pl.safe_speed(Obstacles.empty()) == pytest.approx(min(free, 15.0))
    huge = Obstacles(("big",), np.array([[0.0, 40, 0]]), np.zeros((1, 3)), np.array([30.0]))
    assert pl.safe_speed(huge) == pytest.approx(0.5)  # floor: the range cannot stop it


def _pocket_world() -> World:
    """A closed pocket: 5 rings of 8 spheres (r = 3 m, 4.5 m apart, inflated spheres
    overlapping) along x = 30..46 m around the route, and a 3 x 3 wall at x = 50 m. The
    mouth faces the start; from inside, every way forward is blocked."""
    g = (-4.5, 0.0, 4.5)
    pos = [[50.0, y, 10 + z] for y in g for z in g]
    pos += [[x, y, 10 + z] for x in range(30, 50, 4) for y in g for z in g
            if (y, z) != (0.0, 0.0)]
    n = len(pos)
    return World.free([f"w{i}" for i in range(n)], pos, np.zeros((n, 3)), [3.0] * n)


def test_static_pocket_backs_off_and_goes_around():
    """Trapped in the pocket (no progress for STUCK_TIME s), the planner backs out along
    its own path and goes around the whole cluster (one virtual sphere); without the
    escape it waits in the pocket until the time-out."""
    lim = VehicleLimits(5.0, 5.0, 0.3, 15.0)
    route = np.array([[0.0, 0, 10], [100.0, 0, 10]])
    world = _pocket_world()
    pl = VoscPlanner(route, lim, PlannerParams())
    ok, clearance, t, decisions, path = fly(pl, world, lim, 80.0)
    assert ok and clearance > 0.0, f"t = {t:.1f} s, at {path[-1]}"
    assert pl._trap.traps == 1
    back = [i for i, d in enumerate(decisions) if d.detail.get("trap") == 1.0]
    assert back, "no back-off"
    i0 = back[0]
    assert path[back[-1], 0] < path[i0, 0] - 10.0  # backed out towards the mouth (x = 30 m)
    assert any(d.detail.get("virtual", 0.0) >= 1.0 for d in decisions[back[-1]:])
    check_limits(decisions, lim)
    base = PlannerParams()
    no_escape = dataclasses.replace(base, escape=dataclasses.replace(base.escape,
                                                                     enabled=False))
    ok, clearance, _, _, path = fly(VoscPlanner(route, lim, no_escape), world, lim,
                                    base.escape.stuck_time + 20.0)
    assert not ok and clearance > 0.0 and 30.0 < path[-1, 0] < 46.0  # held in the pocket


def test_no_trap_while_settling_next_to_an_obstacle_at_the_goal():
    """A slow final settle beside a static obstacle is not a pocket: no back-off."""
    lim = VehicleLimits(5.0, 5.0, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [20.0, 0, 0]])
    world = World.free(["o0"], [[20.0, 2.4, 0]], np.zeros((1, 3)), [1.5])
    pl = VoscPlanner(route, lim, PlannerParams(goal_tolerance=1e-4))  # settles for > 4 s
    ok, clearance, _, decisions, _ = fly(pl, world, lim, 40.0)
    assert ok and clearance > 0.0
    assert pl._trap.traps == 0 and not any(d.detail.get("trap") for d in decisions)


def past_blockage_def(pl: VoscPlanner, obstacles: Obstacles):
    """_past_blockage as one (K, N) test of every look-ahead point (the plain definition)."""
    g = pl._global
    if len(obstacles) == 0 or g.duration <= 0.0:
        return None
    horizon = 2.0 * pl.limits.sensing_range / max(pl.cruise, 1e-3)
    step = max(1, int(round(0.2 / g.sample_step)))
    i0 = int(g.progress / g.sample_step)
    idx = np.arange(i0, min(i0 + int(horizon / g.sample_step) + 1, len(g.pos)), step)
    if len(idx) < 2:
        return None
    pts = g.pos[idx]
    r = obstacles.radius + pl.limits.body_radius + pl.params.margin + 0.3  # BUFFER
    diff = pts[:, None, :] - obstacles.position[None]
    blocked = (np.einsum("kni,kni->kn", diff, diff) < (r * r)[None]).any(axis=1)
    lead = min(len(idx) - 1, max(1, int(round(g.lead / (step * g.sample_step)))))
    if not blocked[: lead + 1].any():
        return None
    first = int(np.argmax(blocked))
    clear = np.flatnonzero(~blocked[first:])
    return pts[-1] if len(clear) == 0 else pts[first + int(clear[0])]


@pytest.mark.parametrize("seed", range(40))
def test_past_blockage_tests_points_in_order_with_the_same_answer(seed):
    """The in-order compiled scan finds the point the full test finds:
    walls of obstacles along the route (long blocked stretches, up to the last point),
    scattered ones, none in the way."""
    rng = np.random.default_rng(seed)
    limits = VehicleLimits(max_speed=5.0, max_accel=5.0, body_radius=0.2, sensing_range=15.0)
    route = np.array([[0.0, 0.0, 10.0], [60.0, 20.0, 10.0], [120.0, 0.0, 12.0]])
    pl = VoscPlanner(route, limits, PlannerParams(cruise_speed=float(rng.uniform(1.0, 5.0))))
    g = pl._global
    for _ in range(5):
        g.progress = float(rng.uniform(0.0, g.duration))
        s = g.progress + rng.uniform(-1.0, 8.0, int(rng.integers(1, 60)))
        on_route = np.array([g.state(x)[0] for x in s])
        n_far = int(rng.integers(0, 30))
        pos = np.vstack([on_route + rng.normal(0.0, rng.choice([0.2, 1.0, 3.0]),
                                                on_route.shape),
                         rng.uniform(-20.0, 140.0, (n_far, 3))])
        ob = Obstacles(tuple(map(str, range(len(pos)))), pos, np.zeros_like(pos),
                       rng.uniform(0.1, 2.5, len(pos)))
        want = past_blockage_def(pl, ob)
        got = pl._past_blockage(ob)
        assert (got is None) == (want is None)
        if want is not None:
            assert got.tobytes() == want.tobytes()
