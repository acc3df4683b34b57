"""Cubic uniform B-splines: knots, the Cox-de Boor basis, `BSpline` (evaluation
vectorised over parameters, derivatives as lower-degree B-splines from control point
differences), `curvature` and the interpolating spline through a route. Frame ENU, m."""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

DEGREE = 3
_SITE_SHIFT = 0.75  # a waypoint may sit this many knot intervals from its own knot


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
        # the last non-empty knot span: the domain's end belongs to it (a knot vector that
        # repeats its end more than degree + 1 times has empty spans there)
        last = n - 1
        while last > self.degree and not self.knots[last] < self.knots[last + 1]:
            last -= 1
        object.__setattr__(self, "_last", last)

    def point(self, u: float) -> list[float]:
        """C(u) for one parameter by de Boor's algorithm on plain floats (fast scalar path)."""
        kl, cl, p = self._kl, self._cl, self.degree  # type: ignore[attr-defined]
        n = len(cl)
        lo, hi = kl[p], kl[n]
        u = lo if u < lo else (hi if u > hi else u)
        span = bisect.bisect_right(kl, u) - 1
        last = self._last  # type: ignore[attr-defined]
        span = p if span < p else (last if span > last else span)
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
        span = np.searchsorted(self.knots, u, side="right") - 1
        return np.clip(span, self.degree, self._last)  # type: ignore[attr-defined]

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


def assign_sites(uw: np.ndarray, m: int) -> np.ndarray | None:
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
