"""B-spline basis, derivatives, curvature, global and local trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline as ScipyBSpline

from vosc_mission.core.bspline import (
    BSpline,
    GlobalTrajectory,
    LocalTrajectory,
    cox_de_boor,
    curvature,
    interpolating_spline,
    local_bspline,
    open_uniform_knots,
)

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-60.0, 60.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, coord)


def dense_times(traj, n: int = 4001) -> np.ndarray:
    return np.linspace(0.0, traj.duration, n)


def norms(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x, axis=-1)


# ---------------------------------------------------------------------------------------
# basis
# ---------------------------------------------------------------------------------------


@st.composite
def knot_vectors(draw):
    degree = draw(st.integers(0, 4))
    n = draw(st.integers(degree + 1, degree + 8))
    # knots on a 1/8 grid: repeated knots happen, denormal spacings do not
    inner = sorted(draw(st.lists(st.integers(0, 80), min_size=n - degree - 1,
                                 max_size=n - degree - 1)))  # fmt: skip
    inner = [x / 8.0 for x in inner]
    lo, hi = 0.0, 10.0
    knots = np.array([lo] * (degree + 1) + inner + [hi] * (degree + 1))
    return knots, degree


@FAST
@given(knot_vectors(), st.lists(st.floats(0.0, 10.0), min_size=1, max_size=30))
def test_basis_partition_of_unity_and_nonnegative(kd, us):
    knots, degree = kd
    u = np.array(us)
    basis = cox_de_boor(knots, degree, u)
    assert basis.shape == (u.size, knots.size - degree - 1)
    assert np.all(basis >= -1e-12)
    np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-9)


@FAST
@given(knot_vectors(), st.lists(st.floats(0.0, 10.0), min_size=1, max_size=30))
def test_basis_matches_scipy_and_fast_evaluation(kd, us):
    knots, degree = kd
    u = np.array(us)
    n = knots.size - degree - 1
    ctrl = np.random.default_rng(0).normal(size=(n, 3))
    ours = cox_de_boor(knots, degree, u) @ ctrl
    fast = BSpline(knots, ctrl, degree)(u)
    np.testing.assert_allclose(fast, ours, atol=1e-9)
    # scipy's last interval is half-open too: evaluate strictly inside the domain
    inside = u < knots[-1]
    if np.any(inside):
        ref = ScipyBSpline(knots, ctrl, degree, extrapolate=False)(u[inside])
        np.testing.assert_allclose(ours[inside], ref, atol=1e-9)


def test_basis_local_support():
    knots = open_uniform_knots(6)
    basis = cox_de_boor(knots, 3, np.linspace(0, 6, 121))
    assert np.all(np.count_nonzero(basis > 1e-15, axis=1) <= 4)
    # the uniform interior value at a knot: (1, 4, 1)/6
    interior = cox_de_boor(knots, 3, np.array([3.0]))[0]
    np.testing.assert_allclose(interior[3:6], [1 / 6, 4 / 6, 1 / 6], atol=1e-12)


@FAST
@given(st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_derivative_against_finite_differences(m, seed):
    rng = np.random.default_rng(seed)
    knots = open_uniform_knots(m)
    spline = BSpline(knots, rng.normal(size=(m + 3, 3)) * 5.0)
    u = rng.uniform(0.01, m - 0.01, size=20)
    h = 1e-5
    fd1 = (spline(u + h) - spline(u - h)) / (2 * h)
    np.testing.assert_allclose(spline.derivative()(u), fd1, atol=1e-5)
    d1 = spline.derivative()
    fd2 = (d1(u + h) - d1(u - h)) / (2 * h)
    np.testing.assert_allclose(spline.derivative(2)(u), fd2, atol=1e-4)
    assert spline.derivative(4)(u).shape == (20, 3)
    np.testing.assert_allclose(spline.derivative(4)(u), 0.0)


def test_curvature_of_circle_like_spline():
    radius = 7.0
    ang = np.linspace(0.0, 2 * math.pi, 81)
    circle = np.stack((radius * np.cos(ang), radius * np.sin(ang), np.zeros_like(ang)), axis=1)
    tangent = np.array([0.0, radius * (ang[1] - ang[0]), 0.0])
    spline = interpolating_spline(circle, tangent, tangent)
    u = np.linspace(10, 70, 200)
    k = curvature(spline.derivative()(u), spline.derivative(2)(u))
    np.testing.assert_allclose(k, 1.0 / radius, rtol=2e-3)


def test_curvature_straight_and_stationary_is_zero():
    d1 = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    d2 = np.array([[2.0, 4.0, 6.0], [1.0, 0.0, 0.0]])
    k = curvature(d1, d2)
    assert np.all(np.isfinite(k))
    np.testing.assert_allclose(k, 0.0, atol=1e-12)


def test_interpolating_spline_hits_points():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(9, 3)) * 10
    spline = interpolating_spline(pts, pts[1] - pts[0], pts[-1] - pts[-2])
    np.testing.assert_allclose(spline(np.arange(9.0)), pts, atol=1e-9)
    np.testing.assert_allclose(spline.derivative()(0.0), pts[1] - pts[0], atol=1e-9)


# ---------------------------------------------------------------------------------------
# global trajectory
# ---------------------------------------------------------------------------------------


def check_limits(traj: GlobalTrajectory, max_speed: float, max_accel: float) -> None:
    t = dense_times(traj)
    assert np.all(np.isfinite(traj.position(t)))
    v = norms(traj.velocity(t))
    a = norms(traj.acceleration(t))
    assert v.max() <= max_speed * (1 + 1e-9)
    assert a.max() <= max_accel * (1 + 1e-9)


@FAST
@given(
    st.lists(point, min_size=2, max_size=6),
    st.floats(0.5, 12.0),
    st.floats(0.5, 8.0),
    st.floats(0.5, 10.0),
)
def test_random_routes_pass_waypoints_within_limits(route, vmax, amax, spacing):
    route = np.array(route)
    traj = GlobalTrajectory.through_waypoints(route, vmax, amax, spacing)
    np.testing.assert_allclose(traj.position(traj.waypoint_times), traj.route, atol=1e-6)
    # waypoints closer than 1e-6 m (or 4e-5 of the route length) are merged
    np.testing.assert_allclose(traj.position(0.0), route[0], atol=1e-6)
    np.testing.assert_allclose(traj.position(traj.duration), route[-1], atol=1e-9)
    np.testing.assert_array_equal(traj.goal, route[-1])
    check_limits(traj, vmax, amax)
    np.testing.assert_allclose(traj.velocity(0.0), 0.0, atol=1e-9)
    np.testing.assert_allclose(traj.velocity(traj.duration), 0.0, atol=1e-9)


def test_every_waypoint_is_passed_in_order():
    route = np.array([[0, 0, 0], [20, 0, 0], [20, 20, 5], [0, 20, 10], [0, 0, 10]], float)
    traj = GlobalTrajectory.through_waypoints(route, 5.0, 4.0, 3.0)
    wt = traj.waypoint_times
    assert np.all(np.diff(wt) > 0)
    for w in route:
        t = np.linspace(0, traj.duration, 20001)
        assert norms(traj.position(t) - w).min() < 1e-3


def test_straight_route_control_points_and_profile():
    route = np.array([[0, 0, 0], [100, 100, 100]], float)
    spacing = 5.0
    traj = GlobalTrajectory.through_waypoints(route, 5.0, 5.0, spacing)
    length = float(np.linalg.norm(route[1] - route[0]))
    # N = ceil(L/dl) + 1 interpolation points, + 2 control points for the end tangents
    assert traj.spline.control.shape[0] == math.ceil(length / spacing) + 1 + 2
    assert traj.arc_length == pytest.approx(length, rel=1e-9)
    # straight line: trapezoid profile, t = L/v + v/a
    assert traj.duration == pytest.approx(length / 5.0 + 5.0 / (5.0 * 0.97), rel=1e-3)
    mid = traj.duration / 2
    assert np.linalg.norm(traj.velocity(mid)) == pytest.approx(5.0)
    np.testing.assert_allclose(traj.curvature(np.linspace(0, traj.duration, 50)), 0.0,
                               atol=1e-9)  # fmt: skip


def test_velocity_and_acceleration_are_derivatives_of_position():
    route = np.array([[0, 0, 0], [15, 0, 2], [15, 12, 4], [3, 14, 4]], float)
    traj = GlobalTrajectory.through_waypoints(route, 4.0, 3.0, 2.0)
    t = np.linspace(0.2, traj.duration - 0.2, 300)
    h = 1e-4
    fd_v = (traj.position(t + h) - traj.position(t - h)) / (2 * h)
    np.testing.assert_allclose(traj.velocity(t), fd_v, atol=2e-3 * 4.0)
    fd_a = (traj.velocity(t + h) - traj.velocity(t - h)) / (2 * h)
    err = norms(traj.acceleration(t) - fd_a)
    # tangential acceleration is piecewise constant: allow the few samples on a jump
    assert np.mean(err < 0.05 * 3.0) > 0.95


def test_curvature_limited_speed_in_corner():
    route = np.array([[0, 0, 0], [30, 0, 0], [30, 30, 0]], float)
    traj = GlobalTrajectory.through_waypoints(route, 10.0, 2.0, 3.0)
    t = dense_times(traj)
    k = traj.curvature(t)
    v = norms(traj.velocity(t))
    assert np.all(k * v**2 <= 2.0 * (1 + 1e-9))
    corner = traj.waypoint_times[1]
    assert np.linalg.norm(traj.velocity(corner)) < 10.0 * 0.9


@pytest.mark.parametrize(
    "route",
    [
        [[0, 0, 0], [0, 0, 0], [10, 0, 0], [10, 0, 0], [10, 5, 0]],  # consecutive duplicates
        [[0, 0, 0], [10, 0, 0]],  # two points
        [[0, 0, 0], [0.3, 0.1, 0.0]],  # shorter than the spacing
        [[0, 0, 0], [1e-3, 0, 0], [2e-3, 0, 0]],  # millimetre route
        [[0, 0, 0], [10, 0, 0], [0, 0, 0]],  # full reversal (cusp)
        [[0, 0, 0], [10, 0, 0], [0, 0.01, 0]],  # almost a reversal
    ],
)
def test_degenerate_routes(route):
    route = np.array(route, float)
    traj = GlobalTrajectory.through_waypoints(route, 5.0, 5.0, 5.0)
    assert math.isfinite(traj.duration) and traj.duration > 0
    check_limits(traj, 5.0, 5.0)
    np.testing.assert_allclose(traj.position(traj.duration), route[-1], atol=1e-9)
    np.testing.assert_allclose(traj.position(traj.waypoint_times), traj.route, atol=1e-6)


def test_crowded_waypoints_refine_knots_and_are_all_passed():
    rng = np.random.default_rng(0)
    route = np.vstack([[0, 0, 0], rng.normal(size=(30, 3)) * 0.05 + [5, 0, 0], [[10, 0, 0]]])
    traj = GlobalTrajectory.through_waypoints(route, 5.0, 5.0, 5.0)
    assert traj.route.shape == route.shape  # none merged: all farther apart than 0.4 mm
    assert traj.spline.control.shape[0] > math.ceil(traj.arc_length / 5.0) + 3
    np.testing.assert_allclose(traj.position(traj.waypoint_times), route, atol=1e-6)
    check_limits(traj, 5.0, 5.0)


def test_straight_route_with_irregular_waypoints_does_not_overshoot():
    route = np.array([[0, 0, 0], [0, 0, 0.25], [0, 0, 9.0], [0, 0, 9.1], [0, 0, 26.0]])
    traj = GlobalTrajectory.through_waypoints(route, 4.0, 2.0, 3.5)
    z = traj.position(np.linspace(0.0, traj.duration, 5001))[:, 2]
    assert np.all(np.diff(z) >= -1e-12)  # never flies backwards
    assert traj.arc_length == pytest.approx(26.0, rel=1e-9)


def test_single_point_route_is_stationary():
    traj = GlobalTrajectory.through_waypoints(np.array([[1, 2, 3], [1, 2, 3]], float), 5, 5, 5)
    assert traj.duration == 0.0
    np.testing.assert_allclose(traj.position(3.0), [1, 2, 3])
    np.testing.assert_allclose(traj.velocity(np.array([0.0, 1.0])), 0.0)
    p, v, a = traj.state(1.0)
    np.testing.assert_allclose(p, [1, 2, 3])
    np.testing.assert_allclose(np.concatenate((v, a)), 0.0)
    assert traj.arc_length == 0.0 and traj.waypoint_times.shape == (1,)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"route": np.zeros((0, 3))},
        {"route": np.zeros((3, 2))},
        {"route": np.array([[0, 0, 0], [np.nan, 0, 0]])},
        {"max_speed": 0.0},
        {"max_accel": -1.0},
        {"spacing": float("inf")},
    ],
)
def test_bad_input_raises_value_error(kwargs):
    args = {"route": np.array([[0, 0, 0], [10, 0, 0]], float), "max_speed": 5.0,
            "max_accel": 5.0, "spacing": 5.0} | kwargs  # fmt: skip
    with pytest.raises(ValueError):
        GlobalTrajectory.through_waypoints(**args)


def test_time_clamping_and_shapes():
    traj = GlobalTrajectory.through_waypoints(np.array([[0, 0, 0], [10, 5, 0]], float), 3, 2, 2)
    assert traj.position(0.5).shape == (3,)
    assert traj.position(np.array([0.5, 1.0])).shape == (2, 3)
    assert traj.curvature(np.array([0.5, 1.0])).shape == (2,)
    np.testing.assert_allclose(traj.position(-5.0), traj.position(0.0))
    np.testing.assert_allclose(traj.position(traj.duration + 9), traj.goal)
    np.testing.assert_allclose(traj.velocity(traj.duration + 9), 0.0, atol=1e-9)


# ---------------------------------------------------------------------------------------
# local trajectory
# ---------------------------------------------------------------------------------------


def check_local(lt: LocalTrajectory, p0, v0, pr, vr, vmax, amax) -> None:
    np.testing.assert_allclose(lt.position(0.0), p0, atol=1e-8)
    np.testing.assert_allclose(lt.velocity(0.0), v0, atol=1e-8)
    np.testing.assert_allclose(lt.position(lt.duration), pr, atol=1e-8)
    np.testing.assert_allclose(lt.velocity(lt.duration), vr, atol=1e-8)
    t = dense_times(lt)
    if lt.feasible:
        allow = max(vmax, np.linalg.norm(v0), np.linalg.norm(vr))
        assert norms(lt.velocity(t)).max() <= allow * (1 + 1e-6)
        assert norms(lt.acceleration(t)).max() <= amax * (1 + 1e-6)


def test_local_bspline_replans_back_onto_global():
    traj = GlobalTrajectory.through_waypoints(np.array([[0, 0, 0], [100, 100, 100]], float),
                                              5.0, 5.0, 5.0)  # fmt: skip
    t0, t_rejoin = 2.0, 9.0
    p0, v0 = traj.position(t0), traj.velocity(t0)
    insertion = traj.position(5.0) + np.array([4.0, -4.0, 0.0])
    pr, vr = traj.position(t_rejoin), traj.velocity(t_rejoin)
    lt = local_bspline(p0, v0, insertion, pr, vr, 5.0, 5.0)
    assert lt.feasible
    check_local(lt, p0, v0, pr, vr, 5.0, 5.0)
    np.testing.assert_allclose(lt.position(lt.via_times[0]), insertion, atol=1e-8)
    # the switch back is smooth: global continues from the rejoin state
    np.testing.assert_allclose(lt.goal, pr)


@FAST
@given(
    st.tuples(coord, coord, coord),
    st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(-4, 4)),
    st.lists(point, min_size=0, max_size=3),
    st.tuples(coord, coord, coord),
    st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(-4, 4)),
)
def test_local_bspline_random_continuity_and_limits(p0, v0, vias, pr, vr):
    p0, v0, pr, vr = map(np.array, (p0, v0, pr, vr))
    vias = np.array(vias, float).reshape(-1, 3)
    lt = local_bspline(p0, v0, vias, pr, vr, 7.0, 4.0)
    assert np.isfinite(lt.duration) and lt.duration > 0
    check_local(lt, p0, v0, pr, vr, 7.0, 4.0)
    if len(vias):
        np.testing.assert_allclose(lt.position(lt.via_times), vias, atol=1e-7)


def test_local_bspline_degenerate_same_point_and_fixed_duration():
    p = np.array([1.0, 2.0, 3.0])
    lt = local_bspline(p, np.zeros(3), np.zeros((0, 3)), p, np.zeros(3), 5.0, 5.0)
    assert np.all(np.isfinite(lt.position(dense_times(lt))))
    lt2 = local_bspline(p, np.array([5.0, 0, 0]), p + [1, 1, 0], p + [2, 0, 0],
                        np.array([5.0, 0, 0]), 5.0, 5.0, duration=0.01)  # fmt: skip
    assert lt2.duration == pytest.approx(0.01)
    assert not lt2.feasible
    with pytest.raises(ValueError):
        local_bspline(p, np.array([np.nan, 0, 0]), p, p, np.zeros(3), 5.0, 5.0)


def test_scalar_fast_path_matches_vector_path():
    route = np.array([[0, 0, 0], [12, 0, 1], [12, 9, 3], [-4, 9, 3]], float)
    traj = GlobalTrajectory.through_waypoints(route, 6.0, 3.0, 2.5)
    ts = np.random.default_rng(7).uniform(-1.0, traj.duration + 1.0, 40)
    pos, vel, acc = traj.position(ts), traj.velocity(ts), traj.acceleration(ts)
    for k, t in enumerate(ts):
        np.testing.assert_allclose(traj.position(float(t)), pos[k], atol=1e-9)
        np.testing.assert_allclose(traj.velocity(float(t)), vel[k], atol=1e-9)
        np.testing.assert_allclose(traj.acceleration(float(t)), acc[k], atol=1e-7)
        p, v, a = traj.state(float(t))
        np.testing.assert_allclose(p, pos[k], atol=1e-9)
        np.testing.assert_allclose(v, vel[k], atol=1e-9)
    spline = traj.spline
    us = np.linspace(*spline.domain, 33)
    np.testing.assert_allclose([spline.point(u) for u in us], spline(us), atol=1e-9)
    lt = local_bspline(traj.position(1.0), traj.velocity(1.0), route[1] + [0, 2, 0],
                       traj.position(6.0), traj.velocity(6.0), 6.0, 3.0)  # fmt: skip
    tl = np.linspace(0.0, lt.duration, 17)
    for fn in (lt.position, lt.velocity, lt.acceleration):
        np.testing.assert_allclose([fn(float(t)) for t in tl], fn(tl), atol=1e-9)
