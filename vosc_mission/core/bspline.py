"""Cubic uniform B-splines (Cox-de Boor) and the trajectories built on them.

Frame ENU, metres, seconds. Three layers:

- B-spline mathematics: `cox_de_boor` (full basis matrix by the recursion), `BSpline`
  (evaluation vectorised over parameters, derivatives as lower-degree B-splines from
  control point differences), `curvature` (|C' x C''| / |C'|^3, zero where C' = 0).
- `GlobalTrajectory.through_waypoints`: a clamped cubic B-spline interpolating the route
  (every waypoint, not only start and goal), time-parametrised by a speed profile along arc
  length so |v| <= max_speed and |a| <= max_accel; starts and ends at rest.
- `local_bspline`: a short cubic B-spline in time for replanning, from the current state
  through insertion point(s) to a rejoin point on the global trajectory, position and
  velocity continuous at both ends, duration chosen so the limits hold.

See docs/trajectories.md for the construction choices.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vosc_mission.core import timing

DEGREE = 3
_DUP_TOL = 1e-6  # m, consecutive waypoints closer than this are one waypoint
_ACCEL_SAFETY = 0.97  # the speed profile plans for this fraction of max_accel
_SPEED_RATIO = 1.25  # max |C'| ratio inside one sample interval (else bisect)
_REFINE_DEPTH = 8  # bisection rounds for that
_CUSP_RATIO = 1e-6  # |C'| minimum below this fraction of its median is a cusp (stop there)
_DEEP_DIP = 1e-2  # |C'| minima below this fraction of the median get geometric sampling
_MAX_INTERVALS = 50_000  # spline intervals at most (crowded waypoints refine the knots)
_MERGE_FRACTION = 4e-5  # waypoints closer than this fraction of the route length merge
_SITE_SHIFT = 0.75  # a waypoint may sit this many knot intervals from its own knot
_VERIFY_ROUNDS = 8  # max re-profiling rounds when the between-sample check finds |a| too big


# ----------------------------------------------------------------------------------------
# B-spline mathematics
# ----------------------------------------------------------------------------------------


def open_uniform_knots(n_intervals: int, degree: int = DEGREE) -> np.ndarray:
    """Clamped uniform knot vector on [0, n_intervals]: end knots repeated degree+1 times."""
    if n_intervals < 1:
        raise ValueError(f"n_intervals must be >= 1, got {n_intervals}")
    inner = np.arange(1, n_intervals, dtype=float)
    return np.concatenate(
        (np.zeros(degree + 1), inner, np.full(degree + 1, float(n_intervals)))
    )


def cox_de_boor(knots: np.ndarray, degree: int, u: np.ndarray | float) -> np.ndarray:
    """All basis functions N_(i,degree)(u) by the Cox-de Boor recursion.

    knots: (n + degree + 1,) non-decreasing; u: (K,) or scalar. Returns (K, n) with
    n = len(knots) - degree - 1. The last non-empty knot interval is closed on the right, so
    the basis also sums to one at u = knots[-1]. 0/0 terms (repeated knots) count as 0.
    """
    t = np.asarray(knots, float)
    u = np.atleast_1d(np.asarray(u, float))
    n = t.size - degree - 1
    if n < 1:
        raise ValueError(f"need at least degree+2 knots, got {t.size} for degree {degree}")
    # degree 0: indicator of [t_j, t_(j+1)), the last non-empty interval closed
    left, right = t[:-1], t[1:]
    basis = ((u[:, None] >= left) & (u[:, None] < right)).astype(float)
    nonempty = np.nonzero(right > left)[0]
    if nonempty.size:
        last = nonempty[-1]
        basis[:, last] = np.where(u == right[last], 1.0, basis[:, last])
    for p in range(1, degree + 1):
        m = t.size - p - 1
        d1 = t[p : p + m] - t[:m]
        d2 = t[p + 1 : p + 1 + m] - t[1 : 1 + m]
        with np.errstate(divide="ignore", invalid="ignore"):
            w1 = np.where(d1 > 0, (u[:, None] - t[:m]) / d1, 0.0)
            w2 = np.where(d2 > 0, (t[p + 1 : p + 1 + m] - u[:, None]) / d2, 0.0)
        basis = w1 * basis[:, :m] + w2 * basis[:, 1 : m + 1]
    return basis[:, :n]


def _nonzero_basis(
    knots: np.ndarray, degree: int, span: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """The degree+1 non-zero basis values at u in knot span `span` (triangular Cox-de Boor).

    Same recursion as `cox_de_boor`, restricted to the non-zero functions (NURBS Book A2.2),
    vectorised over K parameters. Returns (K, degree+1): N_(span-degree .. span).
    """
    k = u.size
    out = np.zeros((k, degree + 1))
    out[:, 0] = 1.0
    left = np.zeros((k, degree + 1))
    right = np.zeros((k, degree + 1))
    for j in range(1, degree + 1):
        left[:, j] = u - knots[span + 1 - j]
        right[:, j] = knots[span + j] - u
        saved = np.zeros(k)
        for r in range(j):
            den = right[:, r + 1] + left[:, j - r]
            with np.errstate(divide="ignore", invalid="ignore"):
                tmp = np.where(den != 0, out[:, r] / den, 0.0)
            out[:, r] = saved + right[:, r + 1] * tmp
            saved = left[:, j - r] * tmp
        out[:, j] = saved
    return out


@dataclass(frozen=True)
class BSpline:
    """A B-spline curve C(u) = sum_i N_(i,degree)(u) P_i.

    knots: (n + degree + 1,), control: (n, d) control points (m for positions). Parameters
    outside [knots[degree], knots[n]] are clamped to that domain.
    """

    knots: np.ndarray
    control: np.ndarray
    degree: int = DEGREE

    def __post_init__(self) -> None:
        n = len(self.knots) - self.degree - 1
        if self.control.ndim != 2 or self.control.shape[0] != n:
            raise ValueError(
                f"control points {self.control.shape} do not fit {len(self.knots)} knots "
                f"of degree {self.degree}"
            )
        # plain-float copies for the scalar fast path (`point`)
        object.__setattr__(self, "_kl", np.asarray(self.knots, float).tolist())
        object.__setattr__(self, "_cl", np.asarray(self.control, float).tolist())

    def point(self, u: float) -> list[float]:
        """C(u) for one parameter by de Boor's algorithm on plain floats (fast scalar path)."""
        kl, cl, p = self._kl, self._cl, self.degree  # type: ignore[attr-defined]
        n = len(cl)
        lo, hi = kl[p], kl[n]
        u = lo if u < lo else (hi if u > hi else u)
        span = bisect.bisect_right(kl, u) - 1
        span = p if span < p else (n - 1 if span > n - 1 else span)
        d = [cl[span - p + j] for j in range(p + 1)]
        for r in range(1, p + 1):
            for j in range(p, r - 1, -1):
                i = span - p + j
                den = kl[i + p - r + 1] - kl[i]
                al = (u - kl[i]) / den if den > 0 else 0.0
                be = 1.0 - al
                a, b = d[j - 1], d[j]
                d[j] = [be * x + al * y for x, y in zip(a, b, strict=True)]
        return list(d[p])

    @property
    def domain(self) -> tuple[float, float]:
        n = self.control.shape[0]
        return float(self.knots[self.degree]), float(self.knots[n])

    def _span(self, u: np.ndarray) -> np.ndarray:
        n = self.control.shape[0]
        span = np.searchsorted(self.knots, u, side="right") - 1
        return np.clip(span, self.degree, n - 1)

    def __call__(self, u: np.ndarray | float) -> np.ndarray:
        """Points (K, d) at parameters u (K,), or (d,) for a scalar u."""
        scalar = np.ndim(u) == 0
        lo, hi = self.domain
        uu = np.clip(np.atleast_1d(np.asarray(u, float)), lo, hi)
        span = self._span(uu)
        basis = _nonzero_basis(self.knots, self.degree, span, uu)
        idx = span[:, None] - self.degree + np.arange(self.degree + 1)
        pts = np.einsum("kj,kjd->kd", basis, self.control[idx])
        return pts[0] if scalar else pts

    def derivative(self, order: int = 1) -> BSpline:
        """dC/du as a B-spline of degree-1 with control points p (P_(i+1) - P_i)/(t_(i+p+1) - t_(i+1)).

        Repeated-knot zero denominators give zero control points. Degree 0 derivatives are
        the zero curve.
        """
        spline = self
        for _ in range(order):
            p = spline.degree
            if p == 0:
                zero = np.zeros_like(spline.control)
                spline = BSpline(spline.knots, zero, 0)
                continue
            t, c = spline.knots, spline.control
            n = c.shape[0]
            den = t[p + 1 : p + n] - t[1:n]
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(den > 0, p / den, 0.0)
            dctrl = (c[1:] - c[:-1]) * scale[:, None]
            spline = BSpline(t[1:-1], dctrl, p - 1)
        return spline


def curvature(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Curvature |C' x C''| / |C'|^3 (1/m) from first and second derivatives (..., 3).

    Zero where |C'| is (numerically) zero: a stationary point has no defined curvature; the
    time parametrisation treats such cusps separately.
    """
    d1 = np.asarray(d1, float)
    d2 = np.asarray(d2, float)
    cross = np.linalg.norm(np.cross(d1, d2), axis=-1)
    speed = np.linalg.norm(d1, axis=-1)
    tiny = speed <= 1e-12 * (1.0 + np.linalg.norm(d2, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(tiny, 0.0, cross / np.where(tiny, 1.0, speed) ** 3)
    return k


def interpolating_spline(
    points: np.ndarray,
    start_tangent: np.ndarray,
    end_tangent: np.ndarray,
    sites: np.ndarray | None = None,
) -> BSpline:
    """Clamped uniform cubic B-spline with C(sites[j]) = points[j] and given end tangents.

    m = len(points) - 1 intervals, knots open-uniform on [0, m], m + 3 control points from
    one sparse linear solve. sites: increasing parameters with sites[0] = 0, sites[-1] = m
    and |sites[j] - j| < 2 (Schoenberg-Whitney holds, the system is regular); default the
    knots j = 0..m. Tangents are dC/du at u = 0 and u = m (units of points per unit u).
    """
    q = np.asarray(points, float)
    m = q.shape[0] - 1
    if m < 1:
        raise ValueError("need at least two points to interpolate")
    u = np.arange(m + 1, dtype=float) if sites is None else np.asarray(sites, float)
    knots = open_uniform_knots(m)
    n = m + 3
    # sparse collocation: the 4 non-zero basis values of each site (Cox-de Boor)
    span = np.clip(np.searchsorted(knots, u, side="right") - 1, DEGREE, n - 1)
    vals = _nonzero_basis(knots, DEGREE, span, u)  # (m+1, 4)
    cols = span[:, None] - DEGREE + np.arange(DEGREE + 1)
    # row order: C(0), C'(0), C(sites 1..m-1), C'(m), C(m); unit knot spacing at the ends
    # gives C'(0) = 3 (P1 - P0) and C'(m) = 3 (P_(n-1) - P_(n-2))
    row_of_site = np.concatenate(([0], np.arange(2, m + 1), [m + 2]))
    r_idx = np.concatenate((np.repeat(row_of_site, DEGREE + 1), [1, 1, m + 1, m + 1]))
    c_idx = np.concatenate((cols.ravel(), [0, 1, n - 2, n - 1]))
    data = np.concatenate((vals.ravel(), [-3.0, 3.0, -3.0, 3.0]))
    a = sp.csc_matrix((data, (r_idx, c_idx)), shape=(n, n))
    rhs = np.vstack((q[:1], start_tangent[None], q[1:-1], end_tangent[None], q[-1:]))
    ctrl = spla.splu(a).solve(rhs)
    return BSpline(knots, np.asarray(ctrl), DEGREE)


def _assign_sites(uw: np.ndarray, m: int) -> np.ndarray | None:
    """Knot index for every waypoint parameter uw (increasing, uw[0] = 0, uw[-1] = m).

    Greedy: the nearest free knot after the previous one; None when a waypoint would sit
    more than _SITE_SHIFT knot intervals from its knot (then the caller refines the knots).
    Schoenberg-Whitney needs < 2; the tighter bound keeps crowded waypoints from bending
    the curve into loops.
    """
    k = np.empty(uw.size, dtype=int)
    k[0], prev = 0, 0
    for i in range(1, uw.size - 1):
        ki = max(prev + 1, int(round(uw[i])))
        if ki > m - (uw.size - 1 - i) or abs(ki - uw[i]) > _SITE_SHIFT:
            return None
        k[i], prev = ki, ki
    if prev >= m:
        return None
    k[-1] = m
    return k



def _golden(f, a: np.ndarray, b: np.ndarray, iters: int = 64) -> np.ndarray:
    """Vectorised golden-section search: argmin of f on each bracket [a_i, b_i]."""
    r = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = a.copy(), b.copy()
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        left = fc < fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c_new = b - r * (b - a)
        d_new = a + r * (b - a)
        c, d = np.where(left, c_new, d), np.where(left, c, d_new)
        fnew = f(np.where(left, c, d))
        fc, fd = np.where(left, fnew, fd), np.where(left, fc, fnew)
    return 0.5 * (a + b)


def _sample_grid(
    spline: BSpline,
    d1s: BSpline,
    d2s: BSpline,
    g: int,
    max_speed: float,
    max_accel: float,
    must: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Parameter samples for the time parametrisation and the indices of cusp samples.

    Samples: g per knot interval, the parameters `must` (waypoints), refined curvature peaks
    and |C'| minima (near-cusps, with geometric refinement around deep ones), and bisection
    where |C'| varies fast. Cusps: |C'| minima below _CUSP_RATIO of the median |C'|.
    """
    lo, hi = spline.domain
    n_s = int(round(hi - lo)) * g
    base = np.linspace(lo, hi, n_s + 1)
    half = np.linspace(lo, hi, 2 * n_s + 1)
    dh = (hi - lo) / (2 * n_s)
    k = curvature(d1s(half), d2s(half))
    sp_h = np.linalg.norm(d1s(half), axis=1)
    k_bind = 0.05 * max_accel / max_speed**2
    peak = np.nonzero((k[1:-1] >= k[:-2]) & (k[1:-1] >= k[2:]) & (k[1:-1] > k_bind))[0] + 1
    scale = float(np.median(sp_h)) if sp_h.size else 0.0
    dip = np.nonzero((sp_h[1:-1] <= sp_h[:-2]) & (sp_h[1:-1] <= sp_h[2:])
                     & (sp_h[1:-1] < 0.5 * scale))[0] + 1  # fmt: skip
    snap_pts, plain_pts, cusp_u = [], [], np.zeros(0)
    if peak.size:
        def neg_k(x: np.ndarray) -> np.ndarray:
            return -curvature(d1s(x), d2s(x))

        snap_pts.append(_golden(neg_k, half[peak] - dh, half[peak] + dh, iters=30))
    if dip.size:
        def speed(x: np.ndarray) -> np.ndarray:
            return np.linalg.norm(d1s(x), axis=1)

        ud = _golden(speed, half[dip] - dh, half[dip] + dh)
        snap_pts.append(ud)
        eps = speed(ud)
        c2 = np.linalg.norm(d2s(ud), axis=1)
        # near a deep dip the curvature varies on the scale |C'|min/|C''|: add samples at
        # geometric offsets down to that scale, so kappa v^2 is resolved by samples
        floor = 4e-12 * max(1.0, hi - lo)
        for u0, e, c in zip(ud, eps, c2, strict=True):
            if e >= _DEEP_DIP * scale:
                continue
            width = max(e / max(c, 1e-300), floor)
            kmax = int(min(48, math.ceil(math.log2(max(dh / width, 2.0))) + 2))
            r = dh * 2.0 ** -np.arange(1, kmax + 1)
            plain_pts.append(np.concatenate((u0 - r, u0 + r)))
        cusp_u = ud[eps <= _CUSP_RATIO * max(scale, 1e-300)]
    grid = base
    if snap_pts:
        # a refined point very close to a sample replaces that sample (the sharpest point
        # must itself be a sample); the ends stay put
        add = np.clip(np.concatenate(snap_pts), lo, hi)
        near = np.clip(np.rint((add - lo) / (hi - lo) * n_s).astype(int), 0, n_s)
        snap = np.abs(base[near] - add) <= 1e-6 * (hi - lo) / n_s
        snap &= (near > 0) & (near < n_s)
        grid = base.copy()
        grid[near[snap]] = add[snap]
        grid = np.concatenate((grid, add[~snap]))
    if plain_pts:
        grid = np.concatenate((grid, np.clip(np.concatenate(plain_pts), lo, hi)))
    if snap_pts or plain_pts:
        grid = np.unique(grid)
        keep = np.concatenate(([True], np.diff(grid) > 1e-12 * max(1.0, hi - lo)))
        grid = grid[keep]
        grid[0], grid[-1] = lo, hi
    # waypoint parameters are samples too (exact waypoint times); drop samples crowding them
    must = np.clip(np.asarray(must, float), lo, hi)
    j = np.clip(np.searchsorted(must, grid), 1, must.size - 1)
    gap = np.minimum(np.abs(grid - must[j - 1]), np.abs(grid - must[j]))
    grid = np.union1d(grid[gap > 1e-9 * max(1.0, hi - lo)], must)
    # bisect intervals where |C'| changes by more than _SPEED_RATIO (near-cusps), so the
    # Hermite map u(s) stays accurate there
    for _ in range(_REFINE_DEPTH):
        mid = 0.5 * (grid[:-1] + grid[1:])
        sp_g = np.linalg.norm(d1s(grid), axis=1)
        sp_m = np.linalg.norm(d1s(mid), axis=1)
        trio = np.stack((sp_g[:-1], sp_m, sp_g[1:]))
        split = trio.max(axis=0) > _SPEED_RATIO * np.maximum(trio.min(axis=0), 1e-300)
        split &= np.diff(grid) > 1e-7 * max(1.0, hi - lo)
        if not np.any(split):
            break
        grid = np.sort(np.concatenate((grid, mid[split])))
    cusp_idx = np.unique(np.abs(grid[None, :] - cusp_u[:, None]).argmin(axis=1)) if cusp_u.size \
        else np.zeros(0, dtype=int)
    return grid, cusp_idx


# ----------------------------------------------------------------------------------------
# Trajectories
# ----------------------------------------------------------------------------------------


class Trajectory(Protocol):
    """Evaluation interface shared by the global and the local trajectories.

    t in seconds (scalar -> (3,), array (K,) -> (K, 3)); t outside [0, duration] clamps.
    """

    duration: float

    def position(self, t: np.ndarray | float) -> np.ndarray: ...

    def velocity(self, t: np.ndarray | float) -> np.ndarray: ...

    def acceleration(self, t: np.ndarray | float) -> np.ndarray: ...


def _as_times(t: np.ndarray | float, duration: float) -> tuple[np.ndarray, bool]:
    scalar = np.ndim(t) == 0
    tt = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, duration)
    return tt, scalar


def _out(x: np.ndarray, scalar: bool) -> np.ndarray:
    return x[0] if scalar else x


def _merge_close(r: np.ndarray, tol: float) -> np.ndarray:
    """Drop waypoints within tol (m) of the previously kept one; the goal stays exact."""
    kept = [r[0]]
    for q in r[1:]:
        if float(np.linalg.norm(q - kept[-1])) > tol:
            kept.append(q)
    out = np.array(kept)
    out[-1] = r[-1]
    return out


def _clean_route(route: np.ndarray) -> np.ndarray:
    """Validated (M', 3) route: near-duplicates merged (see _DUP_TOL, _MERGE_FRACTION)."""
    r = np.asarray(route, float)
    if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
        raise ValueError(f"route must have shape (M, 3) with M >= 1, got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("route contains non-finite coordinates")
    out = _merge_close(r, _DUP_TOL)
    total = float(np.sum(np.linalg.norm(np.diff(out, axis=0), axis=1)))
    tol = max(_DUP_TOL, _MERGE_FRACTION * total)
    if tol > _DUP_TOL:
        out = _merge_close(out, tol)
    return out


def _check_limits(max_speed: float, max_accel: float) -> None:
    for name, val in (("max_speed", max_speed), ("max_accel", max_accel)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be finite and > 0, got {val}")


@dataclass
class GlobalTrajectory:
    """Time-parametrised cubic B-spline through a route (ENU, m, s).

    Built by `through_waypoints`; all arrays are over a dense sample grid (G,) along the
    spline parameter u: arc length `_s` (m), speed `_v` (m/s), time `_t` (s), positions
    `_p` (G, 3). Between samples the tangential acceleration is constant and u(s) is a
    cubic Hermite interpolant with du/ds = 1/|C'(u)|.
    """

    spline: BSpline | None
    route: np.ndarray  # (M', 3) waypoints after removing consecutive duplicates
    waypoint_u: np.ndarray  # (M',) spline parameter of each waypoint
    max_speed: float
    max_accel: float
    spacing: float
    _u: np.ndarray
    _s: np.ndarray
    _v: np.ndarray
    _t: np.ndarray
    _at: np.ndarray  # (G-1,) tangential acceleration per interval, m/s^2
    _p: np.ndarray
    _dsdu: np.ndarray  # (G,) |C'(u)| at samples
    _tan_int: np.ndarray  # (G-1, 3) unit chord direction per interval (fallback tangent)
    duration: float = 0.0
    arc_length: float = 0.0
    _d1: BSpline | None = field(default=None, repr=False)
    _d2: BSpline | None = field(default=None, repr=False)

    # -- construction ---------------------------------------------------------------------

    @classmethod
    def through_waypoints(
        cls,
        route: np.ndarray,
        max_speed: float,
        max_accel: float,
        spacing: float = 5.0,
        samples_per_interval: int | None = None,
    ) -> GlobalTrajectory:
        """Interpolating cubic B-spline through every waypoint, at rest at both ends.

        route: (M, 3) ENU m, M >= 1 (consecutive duplicates are merged; one distinct point
        gives a stationary trajectory of duration 0). spacing: control point spacing dl (m):
        leg i of length L_i gets n_i = ceil(L_i/dl) intervals, so the spline interpolates
        sum n_i + 1 points (= ceil(L/dl) + 1 for a straight route: the paper's N) and has
        sum n_i + 3 control points. Speed <= max_speed (m/s), |accel| <= max_accel (m/s^2).
        """
        _check_limits(max_speed, max_accel)
        if not (math.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be finite and > 0, got {spacing}")
        pts = _clean_route(route)
        if pts.shape[0] == 1:
            return cls._stationary(pts, max_speed, max_accel, spacing)

        legs = np.diff(pts, axis=0)
        leg_len = np.linalg.norm(legs, axis=1)
        cum = np.concatenate(([0.0], np.cumsum(leg_len)))
        total = float(cum[-1])
        m = max(1, math.ceil(total / spacing - 1e-9))
        while True:  # refine only when waypoints crowd closer than the knot spacing
            h = total / m
            uw = cum / h
            uw[-1] = float(m)
            k = _assign_sites(uw, m)
            if k is not None:
                break
            if m >= _MAX_INTERVALS:  # unreachable after _clean_route's merge; kept as a guard
                raise ValueError(f"route: waypoints too close together for spacing {spacing} m")
            m = min(2 * m, _MAX_INTERVALS)
        # sites: polyline points at the knots (arc length j h), waypoints at their arc length
        sites = np.arange(m + 1, dtype=float)
        sites[k] = uw
        q = np.stack([np.interp(sites * h, cum, pts[:, c]) for c in range(3)], axis=1)
        q[k] = pts
        dir0 = legs[0] / leg_len[0]
        dir1 = legs[-1] / leg_len[-1]
        spline = interpolating_spline(q, dir0 * h, dir1 * h, sites)
        waypoint_u = uw

        if samples_per_interval is None:
            samples_per_interval = int(np.clip(math.ceil(h / 0.2), 16, 64))
        g = max(4, min(samples_per_interval, max(4, 200_000 // m)))
        return cls._from_spline(spline, pts, waypoint_u, max_speed, max_accel, spacing, g)

    @classmethod
    def _stationary(
        cls, pts: np.ndarray, max_speed: float, max_accel: float, spacing: float
    ) -> GlobalTrajectory:
        p = pts[:1].copy()
        return cls(
            spline=None, route=pts, waypoint_u=np.zeros(1), max_speed=max_speed,
            max_accel=max_accel, spacing=spacing, _u=np.zeros(1), _s=np.zeros(1),
            _v=np.zeros(1), _t=np.zeros(1), _at=np.zeros(0), _p=p, _dsdu=np.zeros(1),
            _tan_int=np.zeros((0, 3)), duration=0.0, arc_length=0.0,
        )  # fmt: skip

    @classmethod
    def _from_spline(
        cls,
        spline: BSpline,
        pts: np.ndarray,
        waypoint_u: np.ndarray,
        max_speed: float,
        max_accel: float,
        spacing: float,
        g: int,
    ) -> GlobalTrajectory:
        d1s, d2s = spline.derivative(), spline.derivative(2)
        u, cusp_idx = _sample_grid(spline, d1s, d2s, g, max_speed, max_accel, waypoint_u)
        p = spline(u)
        d1, d2 = d1s(u), d2s(u)
        speed_u = np.linalg.norm(d1, axis=1)
        # arc length: 2-point Gauss-Legendre on every sub-interval
        du = np.diff(u)
        mid = 0.5 * (u[:-1] + u[1:])
        off = du / (2.0 * math.sqrt(3.0))
        ga = np.linalg.norm(d1s(mid - off), axis=1)
        gb = np.linalg.norm(d1s(mid + off), axis=1)
        ds = 0.5 * du * (ga + gb)
        s = np.concatenate(([0.0], np.cumsum(ds)))

        chord = np.diff(p, axis=0)
        chord_len = np.linalg.norm(chord, axis=1)
        tan_int = np.where(
            chord_len[:, None] > 0, chord / np.maximum(chord_len, 1e-300)[:, None], 0.0
        )
        # A cusp (C' vanishes, relative to the typical |C'|: the route reverses there) must be
        # passed at rest; leaving a cusp from rest keeps kappa v^2 bounded, so its own
        # (infinite) curvature is not spread to the neighbouring samples.
        cusp = np.zeros(u.size, dtype=bool)
        cusp[cusp_idx] = True
        # Curvature bound per sample: analytic curvature at samples and interval midpoints,
        # and the discrete turning rate (angle between successive chords / arc length);
        # then the max over each sample's neighbourhood.
        k_samp = np.where(cusp, 0.0, curvature(d1, d2))
        k_mid = curvature(d1s(mid), d2s(mid))
        k_int = np.maximum(k_mid, np.maximum(k_samp[:-1], k_samp[1:]))
        if tan_int.shape[0] > 1:
            cosang = np.clip(np.sum(tan_int[:-1] * tan_int[1:], axis=1), -1.0, 1.0)
            turn = np.arccos(cosang) / np.maximum(0.5 * (ds[:-1] + ds[1:]), 1e-300)
            turn = np.where(cusp[1:-1], 0.0, turn)
            turn_int = np.zeros_like(k_int)
            turn_int[:-1] = np.maximum(turn_int[:-1], turn)
            turn_int[1:] = np.maximum(turn_int[1:], turn)
            k_int = np.maximum(k_int, turn_int)
        kappa = np.zeros(u.size)
        kappa[:-1] = k_int
        kappa[1:] = np.maximum(kappa[1:], k_int)

        a_plan = _ACCEL_SAFETY * max_accel
        cap = timing.curvature_speed_cap(kappa, max_speed, a_plan)
        cap[cusp] = 0.0
        fractions = np.linspace(0.0, 1.0, 9)
        for _ in range(_VERIFY_ROUNDS):
            v = timing.speed_profile(ds, kappa, cap, a_plan)
            t, at = timing.times_from_profile(ds, v)
            traj = cls(
                spline=spline, route=pts, waypoint_u=waypoint_u, max_speed=max_speed,
                max_accel=max_accel, spacing=spacing, _u=u, _s=s, _v=v, _t=t, _at=at, _p=p,
                _dsdu=speed_u, _tan_int=tan_int, duration=float(t[-1]),
                arc_length=float(s[-1]), _d1=d1s, _d2=d2s,
            )  # fmt: skip
            # safety net: check |a| between samples, slow down where the bound was missed
            tc = (t[:-1, None] + fractions[None] * np.diff(t)[:, None]).ravel()
            acc = np.linalg.norm(traj.acceleration(tc), axis=1).reshape(-1, fractions.size)
            worst = acc.max(axis=1)
            bad = worst > max_accel * (1.0 - 1e-6)
            if not np.any(bad):
                break
            factor = np.sqrt(a_plan / worst[bad]) * 0.9
            ib = np.nonzero(bad)[0]
            cap[ib] = np.minimum(cap[ib], v[ib] * factor)
            cap[ib + 1] = np.minimum(cap[ib + 1], v[ib + 1] * factor)
        return traj

    def __post_init__(self) -> None:
        # plain-float copies of the sample grid for the scalar fast paths
        self._lt = self._t.tolist()
        self._ls = self._s.tolist()
        self._lv = self._v.tolist()
        self._la = self._at.tolist()
        self._lu = self._u.tolist()
        self._ld = self._dsdu.tolist()
        self._lp = self._p.tolist()

    def _state1(self, t: float) -> tuple[float, float, float, int]:
        """Scalar `_state`: (u, speed, tangential accel, interval) at time t (clamped)."""
        tl = self._lt
        t = 0.0 if t < 0.0 else (self.duration if t > self.duration else t)
        i = bisect.bisect_right(tl, t) - 1
        i = 0 if i < 0 else (len(tl) - 2 if i > len(tl) - 2 else i)
        tau = t - tl[i]
        a, v0 = self._la[i], self._lv[i]
        s0, s1 = self._ls[i], self._ls[i + 1]
        sv = min(max(s0 + v0 * tau + 0.5 * a * tau * tau, s0), s1)
        v = max(v0 + a * tau, 0.0)
        h = s1 - s0
        u0, u1 = self._lu[i], self._lu[i + 1]
        if h <= 0.0:
            return u0, v, a, i
        sec = (u1 - u0) / h
        d0, d1 = self._ld[i], self._ld[i + 1]
        m0 = min(1.0 / d0, 3.0 * sec) if d0 > 0 else 3.0 * sec
        m1 = min(1.0 / d1, 3.0 * sec) if d1 > 0 else 3.0 * sec
        x = (sv - s0) / h
        x2 = x * x
        x3 = x2 * x
        u = ((2 * x3 - 3 * x2 + 1) * u0 + (x3 - 2 * x2 + x) * h * m0
             + (-2 * x3 + 3 * x2) * u1 + (x3 - x2) * h * m1)  # fmt: skip
        return u, v, a, i

    def _kin1(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """Scalar (position, velocity, acceleration) as plain lists."""
        u, v, a, i = self._state1(t)
        p = self.spline.point(u)  # type: ignore[union-attr]
        d1 = self._d1.point(u)  # type: ignore[union-attr]
        d2 = self._d2.point(u)  # type: ignore[union-attr]
        sp_u = math.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])
        if sp_u > 1e-12:
            tan = [c / sp_u for c in d1]
            dot = d2[0] * tan[0] + d2[1] * tan[1] + d2[2] * tan[2]
            kv = [(d2[c] - dot * tan[c]) / (sp_u * sp_u) for c in range(3)]
        else:
            tan = self._tan_int[i].tolist()
            kv = [0.0, 0.0, 0.0]
        vel = [c * v for c in tan]
        acc = [tan[c] * a + kv[c] * v * v for c in range(3)]
        return p, vel, acc

    # -- evaluation -------------------------------------------------------------------------

    @property
    def goal(self) -> np.ndarray:
        """Last waypoint (3,), m."""
        return self.route[-1].copy()

    @property
    def start(self) -> np.ndarray:
        """First waypoint (3,), m."""
        return self.route[0].copy()

    @property
    def waypoint_times(self) -> np.ndarray:
        """Time (s) at which the trajectory passes each (de-duplicated) waypoint."""
        return self._time_at_u(self.waypoint_u)

    def _time_at_u(self, uq: np.ndarray) -> np.ndarray:
        if self.spline is None:
            return np.zeros(np.size(uq))
        return np.interp(uq, self._u, self._t)

    def _state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(u, speed, tangential accel, interval index) at clamped times t (K,)."""
        tg = self._t
        i = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, tg.size - 2)
        tau = t - tg[i]
        a = self._at[i]
        v0 = self._v[i]
        s0, s1 = self._s[i], self._s[i + 1]
        sv = np.clip(s0 + v0 * tau + 0.5 * a * tau * tau, s0, s1)
        v = np.clip(v0 + a * tau, 0.0, None)
        # u(s): cubic Hermite on [s0, s1] with slopes du/ds = 1/|C'| (capped for monotonicity)
        h = s1 - s0
        u0, u1 = self._u[i], self._u[i + 1]
        sec = np.where(h > 0, (u1 - u0) / np.where(h > 0, h, 1.0), 0.0)
        with np.errstate(divide="ignore"):
            m0 = np.minimum(1.0 / self._dsdu[i], 3.0 * sec)
            m1 = np.minimum(1.0 / self._dsdu[i + 1], 3.0 * sec)
        x = np.where(h > 0, (sv - s0) / np.where(h > 0, h, 1.0), 0.0)
        x2, x3 = x * x, x * x * x
        u = (
            (2 * x3 - 3 * x2 + 1) * u0
            + (x3 - 2 * x2 + x) * h * m0
            + (-2 * x3 + 3 * x2) * u1
            + (x3 - x2) * h * m1
        )
        return u, v, a, i

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """Position (m) at time t (s): (3,) for scalar t, (K, 3) for t of shape (K,)."""
        if np.ndim(t) == 0 and self.spline is not None:
            return np.array(self.spline.point(self._state1(float(t))[0]))
        tt, scalar = _as_times(t, self.duration)
        if self.spline is None:
            return _out(np.repeat(self._p, tt.size, axis=0), scalar)
        u, _, _, _ = self._state(tt)
        return _out(self.spline(u), scalar)

    def _frames(self, tt: np.ndarray):
        u, v, a, i = self._state(tt)
        d1 = self._d1(u)
        d2 = self._d2(u)
        sp_u = np.linalg.norm(d1, axis=1)
        ok = sp_u > 1e-12
        tan = np.where(ok[:, None], d1 / np.where(ok, sp_u, 1.0)[:, None], self._tan_int[i])
        normal_part = d2 - np.sum(d2 * tan, axis=1)[:, None] * tan
        k_vec = np.where(ok[:, None], normal_part / np.where(ok, sp_u, 1.0)[:, None] ** 2, 0.0)
        return v, a, tan, k_vec

    def velocity(self, t: np.ndarray | float) -> np.ndarray:
        """Velocity (m/s) at time t (s); zero at t <= 0 and t >= duration."""
        if np.ndim(t) == 0 and self.spline is not None:
            return np.array(self._kin1(float(t))[1])
        tt, scalar = _as_times(t, self.duration)
        if self.spline is None:
            return _out(np.zeros((tt.size, 3)), scalar)
        v, _, tan, _ = self._frames(tt)
        return _out(tan * v[:, None], scalar)

    def acceleration(self, t: np.ndarray | float) -> np.ndarray:
        """Acceleration (m/s^2): tangential dv/dt plus normal kappa v^2 (d^2C/ds^2 v^2)."""
        if np.ndim(t) == 0 and self.spline is not None:
            return np.array(self._kin1(float(t))[2])
        tt, scalar = _as_times(t, self.duration)
        if self.spline is None:
            return _out(np.zeros((tt.size, 3)), scalar)
        v, a, tan, k_vec = self._frames(tt)
        return _out(tan * a[:, None] + k_vec * (v * v)[:, None], scalar)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position m, velocity m/s, acceleration m/s^2), each (3,), at one time t (s)."""
        if self.spline is None:
            return self._p[0].copy(), np.zeros(3), np.zeros(3)
        p, v, a = self._kin1(float(t))
        return np.array(p), np.array(v), np.array(a)

    def curvature(self, t: np.ndarray | float) -> np.ndarray:
        """Geometric curvature (1/m) of the path at time t: () for scalar t, (K,) else."""
        tt, scalar = _as_times(t, self.duration)
        if self.spline is None:
            return _out(np.zeros(tt.size), scalar)
        u, _, _, _ = self._state(tt)
        k = curvature(self._d1(u), self._d2(u))
        return k[0] if scalar else k

    def speed(self, t: np.ndarray | float) -> np.ndarray:
        """Scheduled speed (m/s) at time t."""
        tt, scalar = _as_times(t, self.duration)
        if self.spline is None:
            return _out(np.zeros(tt.size), scalar)
        _, v, _, _ = self._state(tt)
        return v[0] if scalar else v

    def arc_length_at(self, t: np.ndarray | float) -> np.ndarray:
        """Arc length (m) travelled along the path at time t."""
        tt, scalar = _as_times(t, self.duration)
        if self.spline is None:
            return _out(np.zeros(tt.size), scalar)
        tg = self._t
        i = np.clip(np.searchsorted(tg, tt, side="right") - 1, 0, tg.size - 2)
        tau = tt - tg[i]
        s = np.clip(self._s[i] + self._v[i] * tau + 0.5 * self._at[i] * tau**2,
                    self._s[i], self._s[i + 1])  # fmt: skip
        return s[0] if scalar else s

    def _time_in_interval(self, i: int, ds: float) -> float:
        """Time (s) at arc length ds (m) past sample i (constant acceleration inside)."""
        v0, a = float(self._v[i]), float(self._at[i])
        disc = max(v0 * v0 + 2.0 * a * ds, 0.0)
        den = v0 + math.sqrt(disc)
        tau = 2.0 * ds / den if den > 0 else 0.0
        return float(min(self._t[i] + tau, self._t[i + 1]))

    def nearest_time(
        self, point: np.ndarray, t_lo: float = 0.0, t_hi: float | None = None
    ) -> float:
        """Time t in [t_lo, t_hi] (s) whose position is closest to `point` (3,) m.

        Coarse: distances to the precomputed samples inside the window (vectorised).
        Fine: projection onto the two chords around the best sample (time from the arc
        length on the chord), then one Gauss-Newton step on |C(t) - point|^2 (skipped
        where the trajectory is at rest), kept only if it gets closer.
        """
        if self.spline is None:
            return 0.0
        hi_t = self.duration if t_hi is None else min(float(t_hi), self.duration)
        lo_t = min(max(float(t_lo), 0.0), hi_t)
        tl = self._lt
        lo = max(bisect.bisect_left(tl, lo_t) - 1, 0)
        hi = min(bisect.bisect_right(tl, hi_t), len(tl) - 1)
        q = np.asarray(point, float).reshape(3)
        diff = self._p[lo : hi + 1] - q
        j = lo + int(np.argmin(np.einsum("ij,ij->i", diff, diff)))
        qx, qy, qz = float(q[0]), float(q[1]), float(q[2])
        pts = self._lp

        def dist2(pp: list[float]) -> float:
            return (pp[0] - qx) ** 2 + (pp[1] - qy) ** 2 + (pp[2] - qz) ** 2

        best_t, best_d = tl[j], dist2(pts[j])
        for a_i in (j - 1, j):
            if a_i < lo or a_i + 1 > hi:
                continue
            pa, pb = pts[a_i], pts[a_i + 1]
            ab = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]]
            den = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
            if den <= 0:
                continue
            f = ((qx - pa[0]) * ab[0] + (qy - pa[1]) * ab[1] + (qz - pa[2]) * ab[2]) / den
            f = min(max(f, 0.0), 1.0)
            d = dist2([pa[0] + f * ab[0], pa[1] + f * ab[1], pa[2] + f * ab[2]])
            if d < best_d:
                best_d = d
                best_t = self._time_in_interval(a_i, f * (self._ls[a_i + 1] - self._ls[a_i]))
        best_t = min(max(best_t, lo_t), hi_t)
        u_b, v_b, _, _ = self._state1(best_t)
        pos = self.spline.point(u_b)
        d1 = self._d1.point(u_b)  # type: ignore[union-attr]
        n1 = math.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])
        vel = [c * v_b / n1 for c in d1] if n1 > 1e-12 else [0.0, 0.0, 0.0]
        vv = vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2]
        if vv > 1e-12:
            step = ((qx - pos[0]) * vel[0] + (qy - pos[1]) * vel[1] + (qz - pos[2]) * vel[2]) / vv
            bound = tl[min(j + 1, len(tl) - 1)] - tl[max(j - 1, 0)]
            cand = min(max(best_t + max(min(step, bound), -bound), lo_t), hi_t)
            u_c = self._state1(cand)[0]
            if dist2(self.spline.point(u_c)) < dist2(pos):
                best_t = cand
        return float(best_t)


# ----------------------------------------------------------------------------------------
# Local replanning spline
# ----------------------------------------------------------------------------------------


@dataclass
class LocalTrajectory:
    """Cubic B-spline in time from the current state back onto the global trajectory.

    `spline` is parametrised by sigma = t / h (h = duration / intervals, s) on
    [0, intervals]; position(t) = C(t/h), velocity = C'(t/h)/h, acceleration = C''/h^2.
    `via_times` (s) are when the via (insertion) points are passed. `feasible` is False
    when no duration up to the search limit kept |v| <= max_speed and |a| <= max_accel
    (the least violating duration is then used).
    """

    spline: BSpline
    duration: float
    via_times: np.ndarray
    feasible: bool
    max_speed: float
    max_accel: float
    _d1: BSpline = field(repr=False, default=None)  # type: ignore[assignment]
    _d2: BSpline = field(repr=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self._d1 = self.spline.derivative()
        self._d2 = self.spline.derivative(2)

    @property
    def _h(self) -> float:
        lo, hi = self.spline.domain
        return self.duration / (hi - lo)

    @property
    def goal(self) -> np.ndarray:
        """Rejoin point (3,), m."""
        return self.spline.control[-1].copy()

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """Position (m) at time t (s) since the start of the local trajectory."""
        if np.ndim(t) == 0:
            tc = min(max(float(t), 0.0), self.duration)
            return np.array(self.spline.point(tc / self._h))
        tt, scalar = _as_times(t, self.duration)
        return _out(self.spline(tt / self._h), scalar)

    def velocity(self, t: np.ndarray | float) -> np.ndarray:
        """Velocity (m/s) at time t (s)."""
        if np.ndim(t) == 0:
            tc, h = min(max(float(t), 0.0), self.duration), self._h
            return np.array(self._d1.point(tc / h)) / h
        tt, scalar = _as_times(t, self.duration)
        return _out(self._d1(tt / self._h) / self._h, scalar)

    def acceleration(self, t: np.ndarray | float) -> np.ndarray:
        """Acceleration (m/s^2) at time t (s)."""
        if np.ndim(t) == 0:
            tc, h = min(max(float(t), 0.0), self.duration), self._h
            return np.array(self._d2.point(tc / h)) / (h * h)
        tt, scalar = _as_times(t, self.duration)
        return _out(self._d2(tt / self._h) / self._h**2, scalar)

    def curvature(self, t: np.ndarray | float) -> np.ndarray:
        """Curvature (1/m) at time t (s)."""
        tt, scalar = _as_times(t, self.duration)
        k = curvature(self._d1(tt / self._h), self._d2(tt / self._h))
        return k[0] if scalar else k

    @property
    def arc_length(self) -> float:
        """Path length (m), by dense sampling."""
        lo, hi = self.spline.domain
        p = self.spline(np.linspace(lo, hi, 64 * int(round(hi - lo)) + 1))
        return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))




@functools.lru_cache(maxsize=16)
def _local_matrices(n_int: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(knots, inverse constraint matrix, C' basis at 3 nodes per interval, C'' basis at knots)
    for a local spline with n_int intervals in sigma (cached: they depend on n_int only).

    Constraint rows: C(0), C'(0), C(1..n_int-1), C'(n_int), C(n_int). The limit checks use
    C' on each interval as a quadratic A + B x + C x^2 (x in [0, 1]): the speed maximum is
    at an end or at a real root of d|C'|^2/dx (a cubic); C'' is linear, so |acceleration|
    peaks at the knots. Both checks are exact.
    """
    knots = open_uniform_knots(n_int)
    n = n_int + 3
    sig_nodes = np.arange(n_int + 1, dtype=float)
    colloc = cox_de_boor(knots, DEGREE, sig_nodes)
    eye = BSpline(knots, np.eye(n))
    d_ends = eye.derivative()(np.array([0.0, float(n_int)]))
    a = np.vstack((colloc[:1], d_ends[:1], colloc[1:-1], d_ends[1:], colloc[-1:]))
    nodes3 = (np.arange(n_int)[:, None] + np.array([0.0, 0.5, 1.0])[None]).ravel()
    bd1 = eye.derivative()(nodes3)  # (3 J, n)
    bd2 = eye.derivative(2)(sig_nodes)  # (J + 1, n)
    for arr in (knots, bd1, bd2):
        arr.setflags(write=False)
    a_inv = np.linalg.inv(a)
    a_inv.setflags(write=False)
    return knots, a_inv, bd1, bd2


def local_bspline(
    position: np.ndarray,
    velocity: np.ndarray,
    via: np.ndarray,
    rejoin_position: np.ndarray,
    rejoin_velocity: np.ndarray,
    max_speed: float,
    max_accel: float,
    duration: float | None = None,
) -> LocalTrajectory:
    """Local replanning trajectory (ENU m, m/s, s).

    A clamped uniform cubic B-spline in time with K+1 equal intervals (K = number of via
    points): C(0) = position, C'(0) = velocity, C(t_j) = via[j] at the interior knots
    t_j = j T/(K+1), C(T) = rejoin_position, C'(T) = rejoin_velocity (pass the global
    trajectory's state at the rejoin time). via: (3,) one insertion point, (K, 3), or (0, 3).

    Without `duration` the shortest T from a geometric grid (starting at the polyline
    length / max_speed and the velocity change / max_accel) is used whose speed stays
    <= max(max_speed, |velocity|, |rejoin_velocity|) and acceleration <= max_accel; a fixed
    `duration` (s) is taken as given and only reported through `.feasible`.
    """
    _check_limits(max_speed, max_accel)
    p0 = np.asarray(position, float).reshape(3)
    v0 = np.asarray(velocity, float).reshape(3)
    pr = np.asarray(rejoin_position, float).reshape(3)
    vr = np.asarray(rejoin_velocity, float).reshape(3)
    vias = np.asarray(via, float).reshape(-1, 3)
    for name, arr in (("position", p0), ("velocity", v0), ("via", vias),
                      ("rejoin_position", pr), ("rejoin_velocity", vr)):  # fmt: skip
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"local_bspline: {name} is not finite")
    k = vias.shape[0]
    n_int = k + 1
    knots, a_inv, bd1, bd2 = _local_matrices(n_int)
    zero = np.zeros((1, 3))
    b0 = np.vstack((p0[None], zero, vias, zero, pr[None]))  # position part
    b1 = np.vstack((zero, v0[None], np.zeros((k, 3)), vr[None], zero))  # times h
    x = a_inv @ b0
    y = a_inv @ b1
    vx = (bd1 @ x).reshape(n_int, 3, 3)  # velocity(h) = vx / h + vy at x = 0, 0.5, 1
    vy = (bd1 @ y).reshape(n_int, 3, 3)
    ax, ay = bd2 @ x, bd2 @ y  # acceleration(h) = ax / h^2 + ay / h
    v_allow = max(max_speed, float(np.linalg.norm(v0)), float(np.linalg.norm(vr))) * (1 + 1e-9)

    def violation(h: np.ndarray) -> np.ndarray:
        """max(speed / allowed, |accel| / max_accel) for each knot spacing h (s), exact."""
        hv = h[:, None, None, None]
        q = vx[None] / hv + vy[None]  # (H, J, 3 nodes, 3)
        q0, qh, q1 = q[:, :, 0], q[:, :, 1], q[:, :, 2]
        ca, cb, cc = q0, -3 * q0 + 4 * qh - q1, 2 * q0 - 4 * qh + 2 * q1
        c3 = 2 * np.sum(cc * cc, axis=-1)
        c2 = 3 * np.sum(cb * cc, axis=-1)
        c1 = np.sum(cb * cb, axis=-1) + 2 * np.sum(ca * cc, axis=-1)
        c0 = np.sum(ca * cb, axis=-1)
        scale = np.sum(ca * ca + cb * cb, axis=-1) + c3
        cubic = c3 > 1e-12 * np.maximum(scale, 1e-300)
        den = np.where(cubic, c3, 1.0)
        comp = np.zeros(c3.shape + (3, 3))
        comp[..., 0, 0], comp[..., 0, 1], comp[..., 0, 2] = -c2 / den, -c1 / den, -c0 / den
        comp[..., 1, 0] = comp[..., 2, 1] = 1.0
        comp = np.where(cubic[..., None, None], comp, 0.0)
        roots = np.clip(np.linalg.eigvals(comp).real, 0.0, 1.0)  # (H, J, 3)
        xs = np.concatenate((np.zeros(c3.shape + (1,)), np.ones(c3.shape + (1,)), roots), -1)
        vel = (ca[..., None, :] + cb[..., None, :] * xs[..., None]
               + cc[..., None, :] * xs[..., None] ** 2)  # fmt: skip
        spd = np.linalg.norm(vel, axis=-1).max(axis=(1, 2))
        acc = np.linalg.norm(ax[None] / hv[..., 0] ** 2 + ay[None] / hv[..., 0], axis=2).max(1)
        return np.maximum(spd / v_allow, acc / (max_accel * (1 + 1e-9)))

    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"local_bspline: duration must be finite and > 0, got {duration}")
        h_best = duration / n_int
        feasible = bool(violation(np.array([h_best]))[0] <= 1.0)
    else:
        poly = np.vstack((p0[None], vias, pr[None]))
        length = float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1)))
        t_min = max(length / max_speed, float(np.linalg.norm(vr - v0)) / max_accel, 1e-3)
        cand = t_min * np.geomspace(1.0, 64.0, 97)
        viol = violation(cand / n_int)
        ok = np.nonzero(viol <= 1.0)[0]
        if ok.size:
            i = int(ok[0])
            if i > 0:  # refine between the last infeasible and the first feasible duration
                fine = np.linspace(cand[i - 1], cand[i], 9)
                vf = violation(fine / n_int)
                cand_t = fine[int(np.nonzero(vf <= 1.0)[0][0])]
            else:
                cand_t = cand[0]
            feasible = True
        else:
            cand_t = cand[int(np.argmin(viol))]
            feasible = False
        h_best = float(cand_t) / n_int
    ctrl = x + h_best * y
    spline = BSpline(knots, ctrl, DEGREE)
    total = h_best * n_int
    return LocalTrajectory(
        spline=spline,
        duration=float(total),
        via_times=np.arange(1, k + 1, dtype=float) * h_best,
        feasible=feasible,
        max_speed=max_speed,
        max_accel=max_accel,
    )
