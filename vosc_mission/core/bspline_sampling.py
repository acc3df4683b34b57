"""The sample grid of a route spline's parameter: dense enough that the speed profile
between samples keeps |v| and |a| within the limits (near-cusps refined). Frame ENU, m."""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.bspline_basis import BSpline, curvature

_SPEED_RATIO = 1.25  # max |C'| ratio inside one sample interval (else bisect)
_REFINE_DEPTH = 8  # bisection rounds for that
_CUSP_RATIO = 1e-6  # |C'| minimum below this fraction of its median is a cusp (stop there)
_DEEP_DIP = 1e-2  # |C'| minima below this fraction of the median get geometric sampling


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


def sample_grid(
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
