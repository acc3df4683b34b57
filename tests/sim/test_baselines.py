"""DWA and ORCA baselines: the Planner contract on random input, closed-loop avoidance."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vosc_mission.core.types import Obstacles, PlannerParams, VehicleLimits
from vosc_mission.mission import parse_mission
from vosc_mission.sim.baselines._common import CommandLimiter, RouteGuide
from vosc_mission.sim.baselines.dwa import DwaPlanner
from vosc_mission.sim.baselines.orca import OrcaPlanner, OrcaUnavailable, orca_available
from vosc_mission.sim.simulator import run_simulation

needs_rvo = pytest.mark.skipif(
    not orca_available(),
    reason="rvo23d (PyPI jt-pyrvo23d, the 'bench' extra) is not importable here",
)
BASELINES = [
    pytest.param(DwaPlanner, id="dwa"),
    pytest.param(OrcaPlanner, id="orca", marks=needs_rvo),
]
LIMITS = VehicleLimits(max_speed=2.0, max_accel=6.0, body_radius=0.2, sensing_range=2.0)
ROUTE = np.array([[0.5, 0.5, 0.1], [9.5, 9.5, 1.0]])

finite = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)


@st.composite
def scene(draw):
    n = draw(st.integers(0, 12))
    pos = np.array([draw(vec3) for _ in range(n)]).reshape(n, 3) * 0.2
    vel = np.array([draw(vec3) for _ in range(n)]).reshape(n, 3) * 0.2
    radius = np.array([draw(st.floats(0.05, 1.5)) for _ in range(n)])
    cov = None
    if n and draw(st.booleans()):
        cov = np.broadcast_to(np.eye(3) * draw(st.floats(0.0, 0.2)) ** 2, (n, 3, 3)).copy()
    return Obstacles(tuple(f"o{i}" for i in range(n)), pos, vel, radius, cov)


@pytest.mark.parametrize("cls", BASELINES)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    steps=st.lists(
        st.tuples(st.floats(0.001, 0.3), vec3, vec3, scene()), min_size=1, max_size=6
    ),
    v0=vec3,
)
def test_contract_finite_bounded_accel_limited(cls, steps, v0):
    """Any input: finite command, |v| <= max_speed, successive commands <= max_accel*dt."""
    planner = cls(ROUTE, LIMITS, PlannerParams())
    t = 0.0
    prev = None
    default_dt = 0.02
    for i, (dt, pos, vel, obs) in enumerate(steps):
        t = t + dt if i else 0.0
        velocity = v0 if i == 0 else vel * 0.1
        cmd = planner.plan(t, pos * 0.5, velocity, obs).velocity
        assert cmd.shape == (3,)
        assert np.all(np.isfinite(cmd))
        assert np.linalg.norm(cmd) <= LIMITS.max_speed * (1 + 1e-9)
        if prev is None:
            ref = velocity
            n = np.linalg.norm(ref)
            if n > LIMITS.max_speed:
                ref = ref * (LIMITS.max_speed / n)
            step = default_dt
        else:
            ref, step = prev, min(dt, 0.25)
        assert np.linalg.norm(cmd - ref) <= LIMITS.max_accel * step * (1 + 1e-9) + 1e-12
        prev = cmd


@pytest.mark.parametrize("cls", BASELINES)
def test_degenerate_inputs(cls):
    """Obstacle on the vehicle, coincident obstacles, zero and non-finite velocity."""
    planner = cls(ROUTE, LIMITS, PlannerParams())
    p = ROUTE[0]
    obs = Obstacles(("a", "b", "c"), np.array([p, p, p + [0.3, 0, 0]]), np.zeros((3, 3)),
                    np.array([0.4, 0.4, 0.4]))
    for k, v in enumerate([np.zeros(3), np.array([np.nan, 0, 0]), np.array([1e9, 0, 0])]):
        cmd = planner.plan(0.02 * k, p, v, obs).velocity
        assert np.all(np.isfinite(cmd)) and np.linalg.norm(cmd) <= LIMITS.max_speed + 1e-9
    bad = planner.plan(0.08, np.array([np.inf, 0, 0]), np.zeros(3), Obstacles.empty())
    assert np.all(np.isfinite(bad.velocity))


@pytest.mark.parametrize("cls", BASELINES)
def test_free_space_heads_along_route_and_stops_at_goal(cls):
    planner = cls(ROUTE, LIMITS, PlannerParams())
    d = planner.plan(0.0, ROUTE[0], np.zeros(3), Obstacles.empty())
    direction = (ROUTE[1] - ROUTE[0]) / np.linalg.norm(ROUTE[1] - ROUTE[0])
    v = d.velocity
    assert np.linalg.norm(v) == pytest.approx(LIMITS.max_accel * 0.02, rel=1e-6)
    # the global B-spline leaves the start along the route direction
    assert float(v @ direction) / np.linalg.norm(v) > 0.95
    done = planner.plan(0.02, ROUTE[-1] + 0.05, np.zeros(3), Obstacles.empty())
    assert done.goal_reached and done.mode == "done"


def test_command_limiter_window_and_first_reference():
    lim = CommandLimiter(LIMITS, default_dt=0.02)
    ref = lim.reference(np.array([5.0, 0.0, 0.0]))  # first call: measured, clipped to 2 m/s
    np.testing.assert_allclose(ref, [2.0, 0.0, 0.0])
    cmd = lim.limit(np.array([-2.0, 0.0, 0.0]), ref, lim.dt(0.0))
    np.testing.assert_allclose(cmd, [2.0 - 6.0 * 0.02, 0.0, 0.0])
    lim.commit(0.0, cmd)
    assert lim.dt(0.1) == pytest.approx(0.1)
    assert lim.dt(10.0) == pytest.approx(0.25)  # a long pause does not allow a jump
    assert lim.dt(0.0) == pytest.approx(0.02)  # time did not advance


def test_route_guide_cruise_then_slows_near_goal():
    route = np.array([[0.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    lim = VehicleLimits(max_speed=5.0, max_accel=2.0, body_radius=0.0, sensing_range=10.0)
    g = RouteGuide(route, lim, PlannerParams(cruise_speed=4.0))
    v = g.preferred(np.array([5.0, 0.0, 0.0]))
    np.testing.assert_allclose(v, [4.0, 0.0, 0.0], atol=1e-6)
    near = g.preferred(np.array([19.0, 0.0, 0.0]))  # 1 m left: sqrt(2 * 1) m/s
    assert np.linalg.norm(near) == pytest.approx(np.sqrt(2.0), rel=1e-6)
    assert near[0] > 0


def test_orca_missing_module_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rvo23d", None)  # import now raises ImportError
    with pytest.raises(OrcaUnavailable, match=r"pip install 'vosc-mission\[bench\]'"):
        OrcaPlanner(ROUTE, LIMITS, PlannerParams())
    assert not orca_available()


HEAD_ON = """
name: head-on
frame: local_enu
vehicle: {max_speed: 2.0, max_accel: 6.0, body_radius: 0.2, sensing_range: 3.0}
route: [[0, 0, 1], [12, 0, 1]]
obstacles:
  - {id: head-on, position: [9, OFFSET, 1], velocity: [-1.0, 0, 0], radius: 0.4}
"""


@pytest.mark.parametrize(
    ("cls", "offset"),
    [
        pytest.param(DwaPlanner, 0.0, id="dwa-exact"),
        pytest.param(DwaPlanner, 0.05, id="dwa-offset"),
        pytest.param(OrcaPlanner, 0.0, id="orca-exact", marks=needs_rvo),
        pytest.param(OrcaPlanner, 0.05, id="orca-offset", marks=needs_rvo),
    ],
)
def test_closed_loop_head_on_avoided(cls, offset):
    """Straight route, an obstacle coming the other way on (or next to) the route."""
    m = parse_mission(HEAD_ON.replace("OFFSET", str(offset)), source="<head-on>")
    s = run_simulation(m, cls(m.route, m.vehicle, m.planner))
    assert s.success, s.to_dict()
    assert s.min_clearance_m > 0.0
    assert s.max_speed_mps <= m.vehicle.max_speed + 1e-6


def test_closed_loop_straight_route_without_avoidance_would_collide():
    """The head-on scenario is a real threat: flying the route straight meets the obstacle."""
    m = parse_mission(HEAD_ON.replace("OFFSET", "0.0"), source="<head-on>")

    class Straight:
        name = "straight"

        def plan(self, t, position, velocity, obstacles):
            from vosc_mission.core.types import PlanDecision

            return PlanDecision(np.array([2.0, 0.0, 0.0]))

    s = run_simulation(m, Straight())
    assert s.contact
