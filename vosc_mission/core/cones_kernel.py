"""Compiled obstacle geometry (numba): `core.cones.relative_cones` in one pass, and the
blocked-route scan of the planner's reference (`VoscPlanner._past_blockage`).

Same fields, same formulas and the same degenerate-case values as the vectorised
definition in core.cones (which documents them); ENU, m, m/s, s, rad.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TINY = 1e-12  # same as core.cones.TINY


@njit(cache=True, error_model="numpy")
def relative_cones_k(p, v, pos, vel, rad, cov, has_cov, extra, z, sensing_range, horizon):
    """Cone fields for the vehicle at p (3,) m with velocity v (3,) m/s and N obstacles
    (pos, vel (N, 3), rad (N,), cov (N, 3, 3) m^2 used when has_cov). extra (m): body
    radius + margin added to every radius; z: risk quantile of the Eq. 7 inflation.
    Returns (d, dist, u, radius, v_rel, alpha, beta, ttc, inside, in_range, approaching,
    threat)."""
    n = pos.shape[0]
    d = np.empty((n, 3))
    u = np.empty((n, 3))
    v_rel = np.empty((n, 3))
    dist = np.empty(n)
    radius = np.empty(n)
    alpha = np.empty(n)
    beta = np.empty(n)
    ttc = np.empty(n)
    inside = np.empty(n, np.bool_)
    in_range = np.empty(n, np.bool_)
    approaching = np.empty(n, np.bool_)
    threat = np.empty(n, np.bool_)
    for i in range(n):
        dx, dy, dz = pos[i, 0] - p[0], pos[i, 1] - p[1], pos[i, 2] - p[2]
        dd = dx * dx + dy * dy + dz * dz
        di = math.sqrt(dd)
        if di <= TINY:
            ux, uy, uz = -0.0, -0.0, -1.0  # on top: -up, the escape climbs
        else:
            ux, uy, uz = dx / di, dy / di, dz / di
        r = max(rad[i], 0.0) + extra
        if has_cov and z > 0.0:
            s = cov[i]
            t0 = s[0, 0] * ux + s[0, 1] * uy + s[0, 2] * uz
            t1 = s[1, 0] * ux + s[1, 1] * uy + s[1, 2] * uz
            t2 = s[2, 0] * ux + s[2, 1] * uy + s[2, 2] * uz
            var = t0 * ux + t1 * uy + t2 * uz
            if math.isfinite(var) and var > 0.0:
                r = r + z * math.sqrt(var)
        rx, ry, rz = v[0] - vel[i, 0], v[1] - vel[i, 1], v[2] - vel[i, 2]
        a = rx * rx + ry * ry + rz * rz
        speed_rel = math.sqrt(a)
        moving = speed_rel > TINY
        vu = rx * ux + ry * uy + rz * uz
        cos_b = vu / speed_rel if moving else vu
        b_angle = math.acos(min(max(cos_b, -1.0), 1.0)) if moving else math.pi
        ins = di <= r
        a_angle = 0.5 * math.pi if ins else math.asin(min(r / di, 1.0))
        b = dx * rx + dy * ry + dz * rz
        c = dd - r * r
        disc = b * b - a * c
        if c <= 0.0:
            t = 0.0
        elif b > 0.0 and disc >= 0.0 and moving:
            t = max(c, 0.0) / (b + math.sqrt(max(disc, 0.0)))
        else:
            t = np.inf
        d[i, 0], d[i, 1], d[i, 2] = dx, dy, dz
        u[i, 0], u[i, 1], u[i, 2] = ux, uy, uz
        v_rel[i, 0], v_rel[i, 1], v_rel[i, 2] = rx, ry, rz
        dist[i], radius[i], alpha[i], beta[i], ttc[i] = di, r, a_angle, b_angle, t
        inside[i] = ins
        in_range[i] = di <= sensing_range
        approaching[i] = moving and cos_b > 0.0
        threat[i] = (in_range[i] and not ins and approaching[i] and b_angle < a_angle
                     and t <= horizon)
    return d, dist, u, radius, v_rel, alpha, beta, ttc, inside, in_range, approaching, threat


@njit(cache=True, error_model="numpy")
def _point_blocked(pos, i, centres, r2) -> bool:
    x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
    for j in range(centres.shape[0]):
        dx, dy, dz = x - centres[j, 0], y - centres[j, 1], z - centres[j, 2]
        if (dx * dx + dz * dz) + dy * dy < r2[j]:  # summed as np.einsum sums a 3-row
            return True
    return False


@njit(cache=True, error_model="numpy")
def past_blockage_k(pos, i0, stop, step, centres, r2, lead) -> int:
    """Index k into the look-ahead points pos[i0:stop:step] (m) of the first clear point
    after a blocked stretch that starts within the first `lead` + 1 points (the last
    point when none is clear), or -1 when none of those starts a blockage. A point is
    blocked within sqrt(r2) (m) of an obstacle centre (N, 3) m."""
    n_pts = (stop - i0 + step - 1) // step
    first = -1
    for k in range(min(lead, n_pts - 1) + 1):
        if _point_blocked(pos, i0 + k * step, centres, r2):
            first = k
            break
    if first < 0:
        return -1
    for k in range(first + 1, n_pts):
        if not _point_blocked(pos, i0 + k * step, centres, r2):
            return k
    return n_pts - 1
