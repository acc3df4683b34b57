"""`core.vosc.decide` (one compiled call per planner step) is the planner's steps one by
one: SURPRISE radii, the sensing-limited speed of the sensed obstacles, the capped
reference, `cones_of` and `avoid`."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core import planner as P
from vosc_mission.core.cones import cones_of
from vosc_mission.core.guidance import clip_norm
from vosc_mission.core.types import Obstacles, PlannerParams, VehicleLimits
from vosc_mission.core.vosc import avoid, decide, decide_params

AV = PlannerParams().avoid  # the default avoidance tuning
LIMITS = VehicleLimits(max_speed=5.0, max_accel=5.0, body_radius=0.2, sensing_range=15.0)


def one_by_one(planner: P.VoscPlanner, p, v_ref, v_now, obs: Obstacles, n_sensed: int,
               cone_range: float, sensing_limit: bool):
    lim, prm = planner.limits, planner.params
    v_safe = planner.safe_speed(obs.select(np.arange(len(obs)) < n_sensed), surprise=True)
    if sensing_limit:
        v_ref = clip_norm(v_ref, v_safe)
    cones = cones_of(p, v_ref, obs.position, obs.velocity, P._surprise_radii(obs, AV.surprise),
                     obs.covariance, lim.body_radius, prm.margin, planner._z, cone_range,
                     prm.horizon)
    av = avoid(v_ref, cones, lim.max_speed, prm.horizon, v_now=v_now,
               max_accel=lim.max_accel, latency=AV.latency, buffer=AV.buffer, spare=AV.spare,
               commit=AV.commit)
    return av, v_ref, v_safe


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(0, 24),
    n_virtual=st.integers(0, 2),
    seed=st.integers(0, 2**32 - 1),
    with_cov=st.booleans(),
    sensing_limit=st.booleans(),
    cruise=st.sampled_from([None, 2.0]),
)
def test_decide_is_the_steps_one_by_one(n, n_virtual, seed, with_cov, sensing_limit, cruise):
    rng = np.random.default_rng(seed)
    route = np.array([[0.0, 0.0, 10.0], [100.0, 0.0, 10.0]])
    planner = P.VoscPlanner(route, LIMITS, PlannerParams(cruise_speed=cruise))
    p = np.array([10.0, 0.0, 10.0]) + rng.normal(0, 1, 3)
    v_ref = rng.normal(0, 3, 3)
    v_now = rng.normal(0, 3, 3)
    m = n + n_virtual
    pos = p + rng.normal(0, 5, (m, 3))
    vel = rng.normal(0, 2, (m, 3))
    vel[n:] = 0.0  # virtual spheres are static
    rad = rng.uniform(0.2, 1.5, m)
    cov = None
    if with_cov:
        a = rng.normal(0, 0.2, (m, 3, 3))
        cov = a @ a.transpose(0, 2, 1)
    obs = Obstacles(tuple(f"o{i}" for i in range(m)), pos, vel, rad, cov)
    cone_range = math.inf if n_virtual else LIMITS.sensing_range
    kp = planner._kp  # an immutable record
    if not sensing_limit:
        kp = decide_params(surprise=AV.surprise, extra=0.2 + 0.1, z=planner._z, horizon=10.0,
                           sensing_range=15.0, max_accel=5.0, latency=AV.latency,
                           min_safe_speed=AV.min_safe_speed, cruise=planner.cruise,
                           sensing_limit=False, max_speed=5.0, buffer=AV.buffer,
                           spare=AV.spare, commit=AV.commit)
    got, got_ref, got_safe = decide(p, v_ref, v_now, obs, n, cone_range, kp)
    want, want_ref, want_safe = one_by_one(planner, p, v_ref, v_now, obs, n, cone_range,
                                           sensing_limit)
    # the kernel sums 3-vectors in plain float order where numpy uses BLAS: a few ulps
    assert math.isclose(got_safe, want_safe, rel_tol=1e-14)
    np.testing.assert_allclose(got_ref, want_ref, rtol=0, atol=1e-13)
    assert (got.mode, got.threats, got.feasible) == (want.mode, want.threats, want.feasible)
    np.testing.assert_allclose(got.velocity, want.velocity, rtol=0, atol=1e-9)
    assert got.candidates == want.candidates
    assert math.isclose(got.min_ttc, want.min_ttc, rel_tol=1e-9) or got.min_ttc == want.min_ttc


def test_decide_without_obstacles_keeps_the_capped_reference():
    planner = P.VoscPlanner(np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0]]), LIMITS)
    av, v_ref, v_safe = decide(np.zeros(3), np.array([9.0, 0.0, 0.0]), np.zeros(3),
                               Obstacles.empty(), 0, 15.0, planner._kp)
    assert av.mode == "free" and av.feasible and av.threats == 0
    assert v_safe == planner.safe_speed(Obstacles.empty())
    np.testing.assert_allclose(v_ref, [v_safe, 0.0, 0.0], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(av.velocity, v_ref)
