"""VOSC parameters (known answer: paper experiment 1), minimum deflection, cap
intersections and the avoidance solver's properties and degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tests.oracles import min_deflection_single, vosc_parameters
from vosc_mission.core.cones import relative_cones
from vosc_mission.core.types import Obstacles
from vosc_mission.core.vosc import SearchBudget, avoid, cap_intersections

V_UAV = np.array([5.0, 5.0, 5.0])
V_OBS = np.array([1.0, 1.0, 0.0])
T_DETECT = 1.316  # s, the paper's detection time


def exp1_cones(radius: float):
    ob = Obstacles(("dyn",), (np.array([10.0, 10.0, 20.0]) + V_OBS * T_DETECT)[None],
                   V_OBS[None], np.array([radius]))
    return relative_cones(V_UAV * T_DETECT, V_UAV, ob, 0.0, 0.0, 0.0, 15.0)


def printed(caps) -> tuple[float, float, float, float]:
    """The four VOSC parameters rounded as the paper prints them."""
    return (round(float(caps.r[0]), 2), round(math.degrees(caps.azimuth[0]), 0),
            round(math.degrees(caps.elevation[0]), 1), round(math.degrees(caps.half_size[0]), 2))


def exp1_caps(radius: float):
    c = exp1_cones(radius)
    return vosc_parameters(V_UAV, c.v_obs, c.u, c.alpha)


def test_exp1_vosc_parameters_with_the_effective_radius():
    """Effective radius 6.30 m reproduces the paper's (7.97, 45 deg, 55.9 deg, 23.07 deg)."""
    caps = exp1_caps(6.30)
    assert caps.ok[0]
    assert printed(caps) == (7.97, 45.0, 55.9, 23.07)
    # point B (near generatrix on the speed sphere), close to the printed (5.18, 5.18, 4.69)
    assert np.round(caps.b_point[0], 2).tolist() == [5.15, 5.15, 4.69]
    assert np.linalg.norm(caps.b_point[0]) == pytest.approx(np.linalg.norm(V_UAV))


def test_exp1_effective_radius_is_found_near_6_3_m():
    """Scan R: only a narrow band around 6.30 m prints all four parameters; 5 m does not."""
    radii = np.arange(5.0, 8.0, 0.0005)
    hits = [r for r in radii if printed(exp1_caps(r)) == (7.97, 45.0, 55.9, 23.07)]
    assert hits, "no radius reproduces the printed VOSC parameters"
    lo, hi = min(hits), max(hits)
    assert 6.29 <= lo <= 6.30 <= hi <= 6.31
    assert printed(exp1_caps(5.0)) != (7.97, 45.0, 55.9, 23.07)


def test_exp1_min_deflection_single_preserves_speed_on_the_cone():
    c = exp1_cones(6.3)
    v_new, side = min_deflection_single(V_UAV, c.v_obs, c.u, c.alpha)
    assert side[0] == 1
    assert np.linalg.norm(v_new[0]) == pytest.approx(np.linalg.norm(V_UAV))
    vr = v_new[0] - V_OBS
    beta = math.acos(vr @ c.u[0] / np.linalg.norm(vr))
    assert beta == pytest.approx(c.alpha[0], abs=1e-9)  # on the near generatrix
    # the solver returns the same point (up to its 1e-4 rad padding)
    res = avoid(V_UAV, c, max_speed=10.0)
    assert res.mode == "avoid" and res.threats == 1
    assert np.allclose(res.velocity, v_new[0], atol=5e-3)


def test_faster_obstacle_uses_the_other_root_or_side():
    # Obstacle much faster than the vehicle: the near generatrix may miss the sphere.
    u = np.array([[1.0, 0.0, 0.0]])
    v_obs = np.array([[-9.0, 0.5, 0.0]])
    v_new, side = min_deflection_single(np.array([2.0, 0.0, 0.0]), v_obs, u, np.array([0.3]))
    assert np.all(np.isfinite(v_new))
    if side[0] != 0:
        assert np.linalg.norm(v_new[0]) == pytest.approx(2.0)


def test_cap_intersections_known_geometry():
    m1 = np.array([[1.0, 0.0, 0.0]])
    m2 = np.array([[0.0, 1.0, 0.0]])
    b = np.radians([50.0])
    k, ok = cap_intersections(m1, b, m2, b, 3.0)
    assert ok[0]
    cb = 3.0 * math.cos(b[0])
    for p in k[0]:
        assert np.linalg.norm(p) == pytest.approx(3.0)
        assert p @ m1[0] == pytest.approx(cb) and p @ m2[0] == pytest.approx(cb)
    assert k[0][0][2] == pytest.approx(-k[0][1][2])  # mirror images across the xy plane
    # circles that do not meet, and coaxial caps
    _, ok = cap_intersections(m1, np.radians([10.0]), m2, np.radians([10.0]), 1.0)
    assert not ok[0]
    _, ok = cap_intersections(m1, b, m1, b, 1.0)
    assert not ok[0]


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_cap_intersections_lie_on_both_circles(seed):
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(2, 3))
    m /= np.linalg.norm(m, axis=1)[:, None]
    b = rng.uniform(0.05, 1.5, 2)
    k, ok = cap_intersections(m[:1], b[:1], m[1:], b[1:], 2.0)
    assert np.all(np.isfinite(k))
    if ok[0]:
        for p in k[0]:
            assert np.linalg.norm(p) == pytest.approx(2.0, abs=1e-7)
            assert p @ m[0] == pytest.approx(2.0 * math.cos(b[0]), abs=1e-7)
            assert p @ m[1] == pytest.approx(2.0 * math.cos(b[1]), abs=1e-7)


# -- the solver --------------------------------------------------------------------------


def make(pos, vel, rad, p=None, v=None, margin=0.1):
    p = np.zeros(3) if p is None else p
    v = np.zeros(3) if v is None else v
    pos = np.asarray(pos, float).reshape(-1, 3)
    ob = Obstacles(tuple(str(i) for i in range(len(pos))), pos,
                   np.asarray(vel, float).reshape(-1, 3), np.asarray(rad, float).reshape(-1))
    return relative_cones(p, v, ob, 0.2, margin, 0.0, sensing_range=15.0)


def outside_all(v: np.ndarray, cones, tol: float = 1e-6) -> bool:
    """beta_i >= alpha_i - tol for every cone in range (infinite horizon)."""
    vr = v[None] - cones.v_obs
    n = np.linalg.norm(vr, axis=1)
    cosb = np.einsum("ij,ij->i", vr, cones.u) / np.maximum(n, 1e-300)
    beta = np.where(n > 1e-12, np.arccos(np.clip(cosb, -1, 1)), math.pi)
    return bool(np.all((beta >= cones.alpha - tol) | ~cones.in_range))


def random_scene(rng, n, static):
    pos = rng.uniform(-12, 12, (n, 3))
    rad = rng.uniform(0.2, 2.5, n)
    clear = np.linalg.norm(pos, axis=1) - rad - 0.3 - 0.4  # body + margin + buffer
    pos = np.where((clear < 0)[:, None], pos * ((rad + 1.2) / np.linalg.norm(pos, axis=1)
                                                 + 1.0)[:, None], pos)
    vel = np.zeros((n, 3)) if static else rng.normal(0, 1.5, (n, 3))
    return pos, vel, rad


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), static=st.booleans(),
       ramp=st.booleans())
def test_solution_is_finite_within_limits_and_outside_every_cone(seed, n, static, ramp):
    rng = np.random.default_rng(seed)
    pos, vel, rad = random_scene(rng, n, static)
    v_des = rng.normal(0, 3, 3)
    v_now = v_des + rng.normal(0, 0.5, 3)
    cones = make(pos, vel, rad, v=v_des)
    assume(not (cones.inside & cones.in_range).any())
    kw = {"v_now": v_now, "max_accel": 5.0, "latency": 0.1} if ramp else {}
    res = avoid(v_des, cones, max_speed=6.0, **kw)
    assert np.all(np.isfinite(res.velocity))
    assert np.linalg.norm(res.velocity) <= 6.0 + 1e-9
    if static and not ramp:
        assert res.feasible  # zero velocity is always safe among static spheres
    # (with the velocity-change model even stopping can be too late: then brake, unsafe)
    if res.feasible:
        assert outside_all(res.velocity, cones)
    if res.mode == "free" and np.linalg.norm(v_des) <= 6.0:
        assert np.array_equal(res.velocity, v_des)  # a safe desired velocity is kept


def brute_min_deflection(v_des, cones, samples=60000, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(samples, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    cand = d * np.linalg.norm(v_des)
    vr = cand[:, None, :] - cones.v_obs[None]
    cosb = np.einsum("cti,ti->ct", vr, cones.u) / np.linalg.norm(vr, axis=2)
    ok = (cosb <= np.cos(cones.alpha)[None]).all(axis=1)
    cosang = cand[ok] @ v_des / np.linalg.norm(v_des) ** 2
    return math.degrees(math.acos(min(1.0, cosang.max()))) if ok.any() else None


@pytest.mark.parametrize("scene", [
    # two overlapping cones ahead
    ([[8, 1, 0], [8, -1.5, 0.5]], [2.0, 2.0]),
    # three cones around the route
    ([[8, 1.5, 0], [8, -1.5, 0], [7, 0, 2.0]], [1.5, 1.5, 1.5]),
    # one big, one small
    ([[9, 0, 0], [6, 3.5, 0]], [3.0, 1.0]),
])
def test_multi_obstacle_deflection_is_near_the_brute_force_minimum(scene):
    pos, rad = scene
    v_des = np.array([4.0, 0.0, 0.0])
    cones = make(pos, np.zeros((len(pos), 3)), rad, v=v_des)
    res = avoid(v_des, cones, max_speed=5.0)
    assert res.mode == "avoid" and res.threats >= 1
    assert np.linalg.norm(res.velocity) == pytest.approx(4.0)
    assert outside_all(res.velocity, cones)
    best = brute_min_deflection(v_des, cones)
    assert best is not None
    assert math.degrees(res.deflection) <= best + 1.0


def test_head_on_is_deterministic_and_climbs():
    cones = make([[10, 0, 0]], [[-2, 0, 0]], [1.0], v=np.array([3.0, 0, 0]))
    a = avoid(np.array([3.0, 0, 0]), cones, max_speed=5.0)
    b = avoid(np.array([3.0, 0, 0]), cones, max_speed=5.0)
    assert np.array_equal(a.velocity, b.velocity)
    assert a.mode == "avoid" and a.velocity[2] > 0.0 and abs(a.velocity[1]) < 1e-9
    assert outside_all(a.velocity, cones)
    # straight down the vertical axis: tie-break is east
    cones = make([[0, 0, -10]], [[0, 0, 0]], [1.0], v=np.array([0, 0, -3.0]))
    a = avoid(np.array([0, 0, -3.0]), cones, max_speed=5.0)
    assert a.velocity[0] > 0.0 and outside_all(a.velocity, cones)


def test_inside_inflated_radius_escapes_along_the_normal():
    cones = make([[0.5, 0, 0]], [[0, 0, 0]], [1.0])
    res = avoid(np.array([2.0, 0, 0]), cones, max_speed=4.0)
    assert res.mode == "escape"
    assert np.allclose(res.velocity, [-4.0, 0, 0])
    # obstacle exactly on the vehicle: contact normal undefined -> climb
    cones = make([[0, 0, 0]], [[1, 0, 0]], [1.0])
    res = avoid(np.array([2.0, 0, 0]), cones, max_speed=4.0)
    assert res.mode == "escape" and np.allclose(res.velocity, [0, 0, 4.0])


def test_degenerate_inputs_give_finite_commands():
    v = np.array([2.0, 0, 0])
    cases = [
        make([[6, 0, 0]], [[2, 0, 0]], [1.0], v=v),  # zero relative velocity
        make([[6, 0, 0], [6, 0, 0]], [[0, 0, 0]] * 2, [1.0, 1.0], v=v),  # coincident
        make([[6, 0, 0]], [[-30, 0, 0]], [1.0], v=v),  # much faster than the vehicle
    ]
    for cones in cases:
        res = avoid(v, cones, max_speed=3.0, v_now=v, max_accel=4.0, latency=0.1)
        assert np.all(np.isfinite(res.velocity)) and np.linalg.norm(res.velocity) <= 3.0
    res = avoid(np.array([np.nan, 1, 0]), cases[0], max_speed=3.0)
    assert np.all(np.isfinite(res.velocity))


def test_hundreds_of_obstacles():
    rng = np.random.default_rng(7)
    pos = rng.uniform(-14, 14, (400, 3))
    pos = pos[np.linalg.norm(pos, axis=1) > 2.5]
    vel = rng.normal(0, 1, (len(pos), 3))
    v = np.array([3.0, 0, 0])
    cones = make(pos, vel, np.full(len(pos), 0.4), v=v)
    res = avoid(v, cones, max_speed=4.0, v_now=v, max_accel=5.0, latency=0.1)
    assert np.all(np.isfinite(res.velocity)) and np.linalg.norm(res.velocity) <= 4.0 + 1e-9
    if res.feasible:
        assert outside_all(res.velocity, cones)


def test_fully_blocked_sphere_changes_speed_or_brakes():
    # Static shell of spheres around the vehicle leaves no direction at 3 m/s open beyond
    # ~1 s, but standing still is safe: the solver must end with a safe slower command.
    dirs = []
    for el in np.radians([-60, -30, 0, 30, 60]):
        for az in np.radians(np.arange(0, 360, 30)):
            dirs.append([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    dirs += [[0, 0, 1], [0, 0, -1]]
    pos = 3.0 * np.array(dirs)
    cones = make(pos, np.zeros((len(pos), 3)), np.full(len(pos), 1.2), margin=0.0)
    res = avoid(np.array([3.0, 0, 0]), cones, max_speed=3.0)
    assert res.mode in ("speed", "brake")
    assert res.feasible and outside_all(res.velocity, cones)
    # converging moving shell: zero is not safe either; still a finite command
    cones = make(pos, -0.8 * pos, np.full(len(pos), 1.2), margin=0.0)
    res = avoid(np.array([3.0, 0, 0]), cones, max_speed=3.0)
    assert res.mode == "brake" and np.all(np.isfinite(res.velocity))
    assert np.linalg.norm(res.velocity) <= 3.0 + 1e-9


def _miss(p_rel: np.ndarray, g: np.ndarray) -> float:
    """Closest approach (m) of the relative ray p_rel + g t, t >= 0."""
    t = max(0.0, float(-(p_rel @ g)) / float(g @ g))
    return float(np.linalg.norm(p_rel + g * t))


@pytest.mark.parametrize("ramp", [False, True])
def test_least_bad_dodges_a_faster_obstacle_sideways(ramp):
    """An obstacle overtakes from behind at twice the vehicle's speed and its cone covers
    every velocity the vehicle can fly (R~ / |d| = sin 31 deg > 5 / 10): nothing is safe.
    Fleeing straight ahead has the longest time to collision but hits it centrally;
    the least-bad choice keeps the largest closest approach, sideways."""
    pos, vel = np.array([[-12.0, 0.0, 0.0]]), np.array([[10.0, 0.0, 0.0]])
    v = np.array([5.0, 0.0, 0.0])
    cones = make(pos, vel, [6.2 - 0.2], v=v, margin=0.0)
    kw = {"v_now": v, "max_accel": 5.0, "latency": 0.1} if ramp else {}
    res = avoid(v, cones, max_speed=5.0, horizon=10.0, **kw)
    assert res.mode == "brake" and not res.feasible
    assert np.linalg.norm(res.velocity) <= 5.0 + 1e-9
    p_rel = -pos[0]  # the vehicle relative to the obstacle
    flee = _miss(p_rel, v - vel[0])
    chosen = _miss(p_rel, res.velocity - vel[0])
    # the best any velocity of the 5 m/s sphere can do: 12 m x sin 30 deg
    assert flee == pytest.approx(0.0, abs=1e-9)
    assert chosen >= 0.8 * 12.0 * 0.5
    assert np.hypot(res.velocity[1], res.velocity[2]) >= 3.0  # a sideways dodge


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(17, 120), dense=st.booleans())
def test_cascaded_search_gives_the_full_tests_answer(seed, n, dense):
    """With many cones the search tests the nearest-in-time ones first and completes the
    least-bad choice by branch and bound: same answer as the full test on every candidate
    (dense: obstacles converging on the vehicle, where mostly nothing is safe)."""
    rng = np.random.default_rng(seed)
    pos, vel, rad = random_scene(rng, n, static=False)
    if dense:
        pos = pos * 0.6
        vel = -0.3 * pos + rng.normal(0, 0.5, (n, 3))
    v_des = rng.normal(0, 3, 3)
    v_now = v_des + rng.normal(0, 1.0, 3)
    cones = make(pos, vel, rad, v=v_des)
    assume(not (cones.inside & cones.in_range).any())
    kw = {"v_now": v_now, "max_accel": 5.0, "latency": 0.1, "spare": 0.2, "commit": 0.3}
    fast = avoid(v_des, cones, 6.0, 10.0, **kw)
    full = avoid(v_des, cones, 6.0, 10.0, budget=SearchBudget(cascade=10**9), **kw)  # full test
    assert (fast.mode, fast.feasible) == (full.mode, full.feasible)
    assert np.allclose(fast.velocity, full.velocity, atol=1e-9)
    assert fast.min_ttc == pytest.approx(full.min_ttc, rel=1e-9, abs=1e-12)
