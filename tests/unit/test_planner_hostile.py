"""Hostile geometry for the planner (docs/robustness.md): property tests over random
geometry with the degenerate cases mixed in (zero relative velocity, an obstacle on the vehicle, coincident obstacles, hundreds of
obstacles, covariance or none). The whole VoscPlanner (not only the VOSC solver) must
always return a finite command within max_speed, and, between consecutive steps, within
max_accel * dt."""

from __future__ import annotations

import math
import os

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.unit.test_mission_hostile import plausible_missions
from vosc_mission.core.planner import VoscPlanner
from vosc_mission.core.types import Obstacles, PlannerParams, VehicleLimits
from vosc_mission.mission import parse_mission
from vosc_mission.planners import make_planner

DT = 0.02  # s
# Fixed (derandomized) examples by default, so the suite's time is stable; a longer random
# hunt: VOSC_PLANNER_FUZZ=2000 pytest tests/unit/test_planner_hostile.py
_FUZZ = os.environ.get("VOSC_PLANNER_FUZZ")
MODES = {"track", "avoid", "brake", "escape", "done"}


@st.composite
def scenes(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lim = VehicleLimits(
        max_speed=draw(st.floats(0.5, 12.0)), max_accel=draw(st.floats(0.5, 12.0)),
        body_radius=draw(st.floats(0.0, 1.0)), sensing_range=draw(st.floats(3.0, 60.0)),
    )
    start = rng.uniform(-50, 50, 3)
    goal = start + rng.normal(0, 30, 3)
    if np.linalg.norm(goal - start) < 1.0:
        goal = start + np.array([5.0, 0, 0])
    route = np.array([start, goal])
    p = start + rng.normal(0, 3, 3)
    v = rng.normal(0, 1, 3)
    v *= draw(st.floats(0.0, 1.0)) * lim.max_speed / max(np.linalg.norm(v), 1e-9)
    n = draw(st.sampled_from([0, 1, 2, 3, 8, 40, 300]))
    rad = rng.uniform(0.05, 5.0, n)
    unit = rng.normal(size=(n, 3))
    unit /= np.maximum(np.linalg.norm(unit, axis=1), 1e-12)[:, None]
    dist = rad + lim.body_radius + 1.5 + rng.uniform(0.0, lim.sensing_range, n)  # mostly outside
    pos = p + unit * dist[:, None]
    vel = rng.normal(0, 3, (n, 3))
    toward = rng.random(n) < 0.5  # half of them come at the vehicle: threats
    vel[toward] = -unit[toward] * rng.uniform(0.5, 8.0, (int(toward.sum()), 1))
    if n:
        kinds = draw(st.lists(st.sampled_from(
            ["zero_rel", "on_vehicle", "coincident", "static", "touching", "huge", "fast"]),
            max_size=4, unique=True))
        k = int(rng.integers(0, n))
        if "zero_rel" in kinds:  # moves with the vehicle: relative velocity 0
            vel[: max(1, n // 2)] = v
        if "on_vehicle" in kinds:
            pos[k] = p
        if "coincident" in kinds:  # all at one place
            pos[:] = pos[k]
            vel[:] = vel[k]
        if "static" in kinds:
            vel[:] = 0.0
        if "touching" in kinds:  # surface just at the vehicle
            d = rng.normal(size=3)
            pos[k] = p + d / np.linalg.norm(d) * (rad[k] + lim.body_radius)
        if "huge" in kinds:
            rad[k] = 500.0
        if "fast" in kinds:
            vel[k] = rng.normal(0, 1, 3) * 150.0
    cov = None
    if n and draw(st.booleans()):
        a = rng.normal(0, 0.3, (n, 3, 3))
        cov = a @ np.transpose(a, (0, 2, 1))  # positive semi-definite
    params = PlannerParams(margin=draw(st.floats(0.0, 1.0)), horizon=draw(st.floats(0.5, 20.0)))
    ob = Obstacles(tuple(f"o{i}" for i in range(n)), pos, vel, rad, cov)
    return route, lim, params, p, v, ob


@settings(max_examples=int(_FUZZ) if _FUZZ else 100, deadline=None, derandomize=not _FUZZ,
          database=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene=scenes())
def test_any_geometry_gives_a_finite_command_within_limits(scene) -> None:
    route, lim, params, p, v, ob = scene
    planner = VoscPlanner(route, lim, params)
    prev = None
    for k in range(4):
        t = k * DT
        moved = Obstacles(ob.ids, ob.position + ob.velocity * t, ob.velocity, ob.radius, ob.covariance)
        d = planner.plan(t, p, v, moved)
        u = np.asarray(d.velocity, float)
        assert u.shape == (3,) and np.all(np.isfinite(u)), (k, d)
        assert np.linalg.norm(u) <= lim.max_speed + 1e-9, (np.linalg.norm(u), lim.max_speed)
        if prev is not None:
            assert np.linalg.norm(u - prev) <= lim.max_accel * DT + 1e-9, (u, prev)
        assert d.mode in MODES, d.mode
        assert all(math.isfinite(float(x)) for x in d.detail.values()), d.detail
        prev = u
        # the vehicle follows the command exactly (the worst case for the rate limit)
        p = p + u * DT
        v = u


@settings(max_examples=int(_FUZZ) if _FUZZ else 12, deadline=None, derandomize=not _FUZZ,
          database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(doc=plausible_missions())
def test_every_mission_the_loader_accepts_plans_finite_commands(doc) -> None:
    """No NaN further down: a mission that loads gives a planner (the service's own
    constructor) whose first steps from the start, among the mission's obstacles, are finite
    and within the mission's limits."""
    mission = parse_mission(yaml.safe_dump(doc), "gen.yaml")
    planner = make_planner("vosc", mission)
    world = mission.world()
    lim = mission.vehicle
    p, v = np.array(mission.start, float), np.zeros(3)
    for k in range(3):
        t = k * DT
        d = planner.plan(t, p, v, world.at(t).within(p, lim.sensing_range))
        u = np.asarray(d.velocity, float)
        assert np.all(np.isfinite(u)) and np.linalg.norm(u) <= lim.max_speed + 1e-9, (u, d.mode)
        p, v = p + u * DT, u
