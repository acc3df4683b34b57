"""Relative collision cones: known answers (paper experiment 1), exact time to collision,
Eq. 7 inflation and degenerate inputs (never NaN)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.oracles import inflated_radius, time_to_collision
from vosc_mission.core.cones import relative_cones, risk_quantile
from vosc_mission.core.types import Obstacles

# Experiment 1: UAV p(t) = (5,5,5) t, obstacle (10,10,20) + (1,1,0) t, radius 5 m.
V_UAV = np.array([5.0, 5.0, 5.0])
V_OBS = np.array([1.0, 1.0, 0.0])
P_OBS0 = np.array([10.0, 10.0, 20.0])


def exp1(t: float, radius: float = 5.0) -> Obstacles:
    return Obstacles(("dyn",), (P_OBS0 + V_OBS * t)[None], V_OBS[None], np.array([radius]))


def obstacles(pos, vel, rad, cov=None) -> Obstacles:
    pos = np.asarray(pos, float).reshape(-1, 3)
    return Obstacles(tuple(str(i) for i in range(len(pos))), pos,
                     np.asarray(vel, float).reshape(-1, 3), np.asarray(rad, float).reshape(-1),
                     cov)


def test_exp1_detection_time_is_the_papers_1_316_s():
    # |d(t)|^2 = 2 (10 - 4t)^2 + (20 - 5t)^2 = 225 -> 57 t^2 - 360 t + 375 = 0
    t = (360.0 - math.sqrt(360.0**2 - 4 * 57 * 375)) / (2 * 57)
    assert round(t, 3) == 1.316
    c = relative_cones(V_UAV * t, V_UAV, exp1(t), 0.0, 0.0, 0.0, sensing_range=15.0 + 1e-9)
    assert c.dist[0] == pytest.approx(15.0, abs=1e-9)
    assert c.in_range[0]
    # a millisecond earlier the obstacle is still out of range
    c0 = relative_cones(V_UAV * (t - 1e-3), V_UAV, exp1(t - 1e-3), 0.0, 0.0, 0.0, 15.0)
    assert not c0.in_range[0]


def test_exp1_stated_radius_is_no_threat_but_inflated_radius_is():
    t = 1.316
    c5 = relative_cones(V_UAV * t, V_UAV, exp1(t), 0.0, 0.0, 0.0, 15.0)
    assert math.degrees(c5.alpha[0]) == pytest.approx(19.47, abs=0.01)
    assert math.degrees(c5.beta[0]) == pytest.approx(22.00, abs=0.01)
    assert not c5.threat[0]
    c63 = relative_cones(V_UAV * t, V_UAV, exp1(t), 0.0, 1.3, 0.0, 15.0)  # R = 6.3 m
    assert c63.radius[0] == pytest.approx(6.3)
    assert math.degrees(c63.alpha[0]) == pytest.approx(24.84, abs=0.01)
    assert c63.threat[0] and c63.approaching[0]
    assert 0.0 < c63.ttc[0] < 15.0 / np.linalg.norm(V_UAV - V_OBS)


def test_time_to_collision_known_values():
    d = np.array([[10.0, 0, 0], [10.0, 1.0, 0], [10.0, 3.0, 0], [-10.0, 0, 0], [1.0, 0, 0]])
    v = np.array([[1.0, 0, 0]] * 5)
    r = np.array([2.0, 2.0, 2.0, 2.0, 2.0])
    ttc = time_to_collision(d, v, r)
    assert ttc[0] == pytest.approx(8.0)
    assert ttc[1] == pytest.approx(10.0 - math.sqrt(3.0))
    assert ttc[2] == math.inf  # passes 3 m from the centre
    assert ttc[3] == math.inf  # behind, receding
    assert ttc[4] == 0.0  # already inside


@settings(max_examples=200, deadline=None)
@given(
    d=st.tuples(*[st.floats(-20, 20)] * 3),
    v=st.tuples(*[st.floats(-8, 8)] * 3),
    r=st.floats(0.1, 6.0),
)
def test_time_to_collision_is_the_first_touch(d, v, r):
    d, v = np.array(d), np.array(v)
    ttc = time_to_collision(d[None], v[None], np.array([r]))[0]
    assert not math.isnan(ttc) and ttc >= 0.0
    ts = np.linspace(0.0, 30.0, 3001)
    dist = np.linalg.norm(d[None] - v[None] * ts[:, None], axis=1)
    if np.linalg.norm(d) <= r:
        assert ttc == 0.0
    elif math.isfinite(ttc):
        assert np.linalg.norm(d - v * ttc) == pytest.approx(r, abs=1e-6 * max(1.0, r))
        assert (dist[ts < ttc - 1e-9] > r - 1e-9).all()
    else:
        assert (dist > r - 1e-6).all()


def test_inflation_eq7():
    z = risk_quantile(0.05)
    assert z == pytest.approx(1.6448536, rel=1e-6)
    assert risk_quantile(0.5) == 0.0
    u = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    s = np.array([np.diag([4.0, 0.0, 0.0])] * 2)  # 2 m std along x only
    r = inflated_radius(np.array([1.0, 1.0]), u, s, z)
    assert r[0] == pytest.approx(1.0 + 2.0 * z)
    assert r[1] == pytest.approx(1.0)  # nothing along y
    assert inflated_radius(np.array([1.0]), u[:1], None, z)[0] == 1.0
    bad = np.array([np.full((3, 3), np.nan)])
    assert inflated_radius(np.array([1.0]), u[:1], bad, z)[0] == 1.0


def test_relative_cones_use_covariance():
    ob = obstacles([[10, 0, 0]], [[0, 0, 0]], [1.0], cov=np.array([np.eye(3) * 0.25]))
    z = risk_quantile(0.05)
    c = relative_cones(np.zeros(3), np.array([1.0, 0, 0]), ob, 0.2, 0.1, z)
    assert c.radius[0] == pytest.approx(1.0 + 0.2 + 0.1 + z * 0.5)
    assert math.sin(c.alpha[0]) == pytest.approx(c.radius[0] / 10.0)


def test_sensing_range_and_horizon_limit_threats():
    ob = obstacles([[20, 0, 0], [8, 0, 0]], [[0, 0, 0], [0, 0, 0]], [1.0, 1.0])
    c = relative_cones(np.zeros(3), np.array([1.0, 0, 0]), ob, 0.0, 0.0, 0.0,
                       sensing_range=15.0, horizon=5.0)
    assert list(c.in_range) == [False, True]
    assert not c.threat.any()  # the near one is 7 s away, beyond the 5 s horizon
    c = relative_cones(np.zeros(3), np.array([2.0, 0, 0]), ob, 0.0, 0.0, 0.0, 15.0, 5.0)
    assert list(c.threat) == [False, True]


def test_degenerate_inputs_are_finite():
    ob = obstacles(
        [[0, 0, 0], [5, 0, 0], [5, 0, 0], [3, 0, 0]],  # on the vehicle, coincident pair
        [[0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0]],  # v_rel = 0 for the last three
        [1.0, 1.0, 1.0, 0.0],
    )
    c = relative_cones(np.zeros(3), np.array([1.0, 0, 0]), ob, 0.0, 0.0, 0.0)
    for name in ("d", "dist", "u", "radius", "alpha", "beta", "v_rel"):
        assert np.all(np.isfinite(getattr(c, name))), name
    assert c.inside[0] and c.ttc[0] == 0.0
    assert np.allclose(c.u[0], [0, 0, -1])  # tie-break: escape climbs
    assert np.allclose(c.beta[1:], math.pi) and not c.threat.any()
    assert c.ttc[1] == math.inf
    empty = relative_cones(np.zeros(3), np.ones(3), Obstacles.empty(), 0.2, 0.1, 1.6)
    assert len(empty) == 0 and empty.threat.shape == (0,)


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 12),
    seed=st.integers(0, 2**32 - 1),
    zero_v=st.booleans(),
)
def test_random_batches_never_nan(n, seed, zero_v):
    rng = np.random.default_rng(seed)
    pos = np.round(rng.normal(0, 5, (n, 3)), 0)  # rounding makes coincident points likely
    vel = np.zeros((n, 3)) if zero_v else rng.normal(0, 2, (n, 3))
    rad = rng.uniform(0, 3, n)
    cov = rng.normal(0, 1, (n, 3, 3))
    cov = cov @ cov.transpose(0, 2, 1)
    v = np.zeros(3) if zero_v else rng.normal(0, 3, 3)
    c = relative_cones(np.zeros(3), v, obstacles(pos, vel, rad, cov), 0.2, 0.1, 1.64, 15, 10)
    for name in ("d", "dist", "u", "radius", "alpha", "beta", "v_rel"):
        assert np.all(np.isfinite(getattr(c, name))), name
    assert np.all(c.ttc >= 0.0) and not np.isnan(c.ttc).any()
    assert np.all((c.alpha >= 0) & (c.alpha <= math.pi / 2 + 1e-12))
    assert np.all(c.threat <= (c.beta < c.alpha))


def relative_cones_def(p, v, ob: Obstacles, body_radius, margin, z, sensing_range, horizon):
    """The plain vectorised definition (np.where guards everywhere, np.linalg-free sums)."""
    d = ob.position - p
    dd = (d * d).sum(axis=1)
    dist = np.sqrt(dd)
    on_top = dist <= 1e-12
    u = d / np.where(on_top, 1.0, dist)[:, None]
    u[on_top] = -np.array([0.0, 0.0, 1.0])  # (-0, -0, -1)
    radius = np.maximum(ob.radius, 0.0) + (body_radius + margin)
    if ob.covariance is not None and z > 0.0 and len(radius):
        var = (np.matmul(ob.covariance, u[:, :, None])[:, :, 0] * u).sum(axis=1)
        var = np.where(np.isfinite(var) & (var > 0.0), var, 0.0)
        radius = radius + z * np.sqrt(var)
    v_rel = v - ob.velocity
    a = (v_rel * v_rel).sum(axis=1)
    speed_rel = np.sqrt(a)
    moving = speed_rel > 1e-12
    cos_b = (v_rel * u).sum(axis=1) / np.where(moving, speed_rel, 1.0)
    beta = np.where(moving, np.arccos(np.minimum(np.maximum(cos_b, -1.0), 1.0)), np.pi)
    inside = dist <= radius
    alpha = np.where(inside, 0.5 * np.pi,
                     np.arcsin(np.minimum(radius / np.where(inside, 1.0, dist), 1.0)))
    b = (d * v_rel).sum(axis=1)
    c = dd - radius * radius
    disc = b * b - a * c
    hit = (b > 0.0) & (disc >= 0.0) & moving
    ttc = np.where(hit, np.maximum(c, 0.0) / np.where(hit, b + np.sqrt(np.maximum(disc, 0.0)),
                                                     1.0), np.inf)
    ttc[c <= 0.0] = 0.0
    in_range = dist <= sensing_range
    approaching = moving & (cos_b > 0.0)
    threat = in_range & ~inside & approaching & (beta < alpha) & (ttc <= horizon)
    return dict(d=d, dist=dist, u=u, radius=radius, v_obs=ob.velocity, v_rel=v_rel,
                alpha=alpha, beta=beta, ttc=ttc, inside=inside, in_range=in_range,
                approaching=approaching, threat=threat)


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(0, 40),
    seed=st.integers(0, 2**32 - 1),
    odd=st.sampled_from(["none", "on_top", "at_rest", "inside", "bad_cov", "no_cov"]),
)
def test_relative_cones_is_its_plain_definition(n, seed, odd):
    """The compiled pass (core/cones_kernel.py) is the plain vectorised definition: the
    same shapes, dtypes, masks and infinities, and every float within a few ulps (its
    sums and acos/asin round differently from numpy's), degenerate rows included (on
    top, at rest, inside, broken covariances, none)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 3, 3)
    v = rng.normal(0, 3, 3)
    pos = p + rng.normal(0, 6, (n, 3))
    vel = rng.normal(0, 2, (n, 3))
    rad = rng.uniform(-0.2, 2.0, n)
    cov = rng.normal(0, 0.3, (n, 3, 3))
    cov = cov @ cov.transpose(0, 2, 1)
    k = rng.integers(0, n) if n else 0
    if n and odd == "on_top":
        pos[k] = p
    elif n and odd == "at_rest":
        vel[k] = v
    elif n and odd == "inside":
        pos[k] = p + 0.1
    elif n and odd == "bad_cov":
        cov[k] = [[np.inf, 0, 0], [0, -1.0, 0], [0, 0, np.nan]][k % 3]
        cov[(k + 1) % n] = -np.eye(3)
    ob = obstacles(pos, vel, rad, None if odd == "no_cov" else cov)
    with np.errstate(invalid="ignore"):  # inf * 0 in a broken covariance: NaN, dropped
        got = relative_cones(p, v, ob, 0.2, 0.1, 1.64, 15.0, 10.0)
        want = relative_cones_def(p, v, ob, 0.2, 0.1, 1.64, 15.0, 10.0)
    for name, w in want.items():
        g = getattr(got, name)
        assert g.shape == w.shape and g.dtype == w.dtype, name
        if w.dtype == bool:
            assert np.array_equal(g, w), name
        else:
            np.testing.assert_allclose(g, w, rtol=1e-14, atol=1e-14, err_msg=name)
            assert np.array_equal(np.signbit(g[g == 0.0]), np.signbit(w[g == 0.0])), name


def test_the_vehicles_own_covariance_widens_the_inflation_along_the_line_of_sight() -> None:
    """Eq. 7 with the relative covariance = track + own: an obstacle 10 m east, track
    variance 0.04 m^2 east, own variance 0.05 m^2 east -> R~ grows by z * sqrt(0.09)."""
    from vosc_mission.core.cones import relative_cones, risk_quantile
    from vosc_mission.core.types import Obstacles

    track = np.diag([0.04, 1.0, 1.0])[None]
    obs = Obstacles(("a",), np.array([[10.0, 0, 0]]), np.zeros((1, 3)), np.array([1.0]), track)
    own = np.diag([0.05, 7.0, 7.0])  # across the line of sight: no effect on R~
    z = risk_quantile(0.05)
    both = obs.with_own_covariance(own)
    assert np.allclose(both.covariance[0], track[0] + own)
    assert obs.with_own_covariance(None) is obs
    c = relative_cones(np.zeros(3), np.zeros(3), both, 0.3, 0.1, z)
    assert abs(c.radius[0] - (1.0 + 0.4 + z * 0.3)) < 1e-12
    bare = Obstacles(("a",), obs.position, obs.velocity, obs.radius)  # no track covariance
    assert np.allclose(bare.with_own_covariance(own).covariance[0], own)
