"""Relative collision cones (paper Sec. II-B) in the compiled search: the cone fields of
every obstacle (Eqs. 7-10: inflated radius, half angle, angle to the relative velocity,
exact time to collision), the generatrix basis of each cone and the packed cone table the
search reads (columns in vosc_params_kernel). Velocity space ENU, m/s; m; s; rad.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.kernel_jit import kernel
from vosc_mission.core.vosc_params_kernel import (
    A10,
    A20,
    CA,
    COS_CAP,
    D0,
    DD,
    DW,
    DW2,
    INSIDE_TOL,
    MVD,
    MVW,
    NCOL,
    OO,
    R2,
    RG2,
    SA,
    SIN_CAP,
    TINY,
    TOL,
    TTC,
    TTCW,
    U0,
    VO0,
    W0,
    WW,
    C,
    dot3,
)


@kernel
def tangent_basis_k(u, v_rel):
    """(w1, w2) (N, 3) unit, perpendicular to the unit axes u (N, 3); see
    core.vosc.tangent_basis (tie-break: climb, or east when u is vertical)."""
    n = u.shape[0]
    w1 = np.empty((n, 3))
    w2 = np.empty((n, 3))
    for i in range(n):
        ux, uy, uz = u[i, 0], u[i, 1], u[i, 2]
        vx, vy, vz = v_rel[i, 0], v_rel[i, 1], v_rel[i, 2]
        p = vx * ux + vy * uy + vz * uz
        cx, cy, cz = vx - p * ux, vy - p * uy, vz - p * uz
        n_cross = math.sqrt(cx * cx + cy * cy + cz * cz)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if n_cross <= 1e-9 * max(speed, TINY) + TINY:
            upx, upy, upz = -uz * ux, -uz * uy, 1.0 - uz * uz
            if math.sqrt(upx * upx + upy * upy + upz * upz) < 1e-6:
                cx, cy, cz = 1.0 - ux * ux, -ux * uy, -ux * uz
            else:
                cx, cy, cz = upx, upy, upz
        nn = max(math.sqrt(cx * cx + cy * cy + cz * cz), TINY)
        cx, cy, cz = cx / nn, cy / nn, cz / nn
        w1[i, 0], w1[i, 1], w1[i, 2] = cx, cy, cz
        w2[i, 0] = uy * cz - uz * cy
        w2[i, 1] = uz * cx - ux * cz
        w2[i, 2] = ux * cy - uy * cx
    return w1, w2


@kernel
def ray_ttc(c, b, a, moving) -> float:
    """Time (s) until the vehicle, moving at w relative to an obstacle whose centre is at
    d from it, comes within R~ of the centre (core.cones.time_to_collision): c = |d|^2 -
    R~^2 (m^2), b = d.w, a = |w|^2; 0 when already within, inf when it never comes (or
    `moving` is false)."""
    if c <= 0.0:
        return 0.0
    disc = b * b - a * c
    if b > 0.0 and disc >= 0.0 and moving:
        return max(c, 0.0) / (b + math.sqrt(max(disc, 0.0)))
    return np.inf


@kernel
def relative_cones_k(p, v, pos, vel, rad, cov, has_cov, extra, z, sensing_range, horizon,
                     angles=True):
    """Cone fields for the vehicle at p (3,) m with velocity v (3,) m/s and N obstacles
    (pos, vel (N, 3), rad (N,), cov (N, 3, 3) m^2 used when has_cov). extra (m): body
    radius + margin added to every radius; z: risk quantile of the Eq. 7 inflation.
    Returns (d, dist, u, radius, v_rel, alpha, beta, ttc, inside, in_range, approaching,
    threat); with angles=False (what the search needs) alpha and beta are NaN and threat
    is False: no asin/acos per obstacle."""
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
        ins = di <= r
        b_angle = a_angle = np.nan
        if angles:
            b_angle = math.acos(min(max(cos_b, -1.0), 1.0)) if moving else math.pi
            a_angle = 0.5 * math.pi if ins else math.asin(min(r / di, 1.0))
        t = ray_ttc(dd - r * r, dx * rx + dy * ry + dz * rz, a, moving)
        d[i, 0], d[i, 1], d[i, 2] = dx, dy, dz
        u[i, 0], u[i, 1], u[i, 2] = ux, uy, uz
        v_rel[i, 0], v_rel[i, 1], v_rel[i, 2] = rx, ry, rz
        dist[i], radius[i], alpha[i], beta[i], ttc[i] = di, r, a_angle, b_angle, t
        inside[i] = ins
        in_range[i] = di <= sensing_range
        approaching[i] = moving and cos_b > 0.0
        threat[i] = (angles and in_range[i] and not ins and approaching[i]
                     and b_angle < a_angle and t <= horizon)
    return d, dist, u, radius, v_rel, alpha, beta, ttc, inside, in_range, approaching, threat


@kernel
def pack_cones(sel, d, dist, u, radius, v_obs, ttc, prm, mo):
    """The cone table cs (T, NCOL) of the relevant cones, rows `sel` (T,) of the cone
    fields (relative_cones_k), for the parameters prm (SearchParams) and the motion mo
    (Motion): the terms of the exact test (Eq. 10 with R~ of Eq. 7), the padded half angle
    asin(R_gen / |d|) + pad of the candidate generation (R_gen = R~ + spare when the
    vehicle is that far outside) and, with the velocity-change model, the terms of
    w = v_now - v_obs."""
    n = sel.shape[0]
    cs = np.zeros((n, NCOL))
    spare, ramp, v_now = prm.spare, mo.ramp, mo.v_now
    cos_pad, sin_pad = math.cos(prm.pad), math.sin(prm.pad)
    for j in range(n):
        i = sel[j]
        for q in range(3):
            cs[j, D0 + q] = d[i, q]
            cs[j, VO0 + q] = v_obs[i, q]
            cs[j, U0 + q] = u[i, q]
        dd = dist[i] * dist[i]
        r2 = radius[i] * radius[i]
        cs[j, DD], cs[j, R2], cs[j, C] = dd, r2, dd - r2
        cs[j, TOL] = INSIDE_TOL * dd
        cs[j, OO] = (v_obs[i, 0] * v_obs[i, 0] + v_obs[i, 1] * v_obs[i, 1]
                     + v_obs[i, 2] * v_obs[i, 2])
        r_gen = radius[i] + spare if dist[i] > radius[i] + 2.0 * spare else radius[i]
        cs[j, RG2] = r_gen * r_gen
        # padded half angle asin(R_gen / |d|) + pad, capped below pi/2, by its cos and sin
        sa0 = min(max(r_gen / max(dist[i], TINY), 0.0), 1.0)
        ca0 = math.sqrt(max(1.0 - sa0 * sa0, 0.0))
        ca = ca0 * cos_pad - sa0 * sin_pad
        sa = sa0 * cos_pad + ca0 * sin_pad
        if ca < COS_CAP:
            ca, sa = COS_CAP, SIN_CAP
        cs[j, CA], cs[j, SA] = ca, sa
        cs[j, TTC] = ttc[i]
        cs[j, MVD] = -dot3(v_obs[i], d[i])
        if ramp:
            wx, wy, wz = v_now[0] - v_obs[i, 0], v_now[1] - v_obs[i, 1], v_now[2] - v_obs[i, 2]
            cs[j, W0], cs[j, W0 + 1], cs[j, W0 + 2] = wx, wy, wz
            dw = d[i, 0] * wx + d[i, 1] * wy + d[i, 2] * wz
            ww = wx * wx + wy * wy + wz * wz
            cs[j, DW], cs[j, DW2], cs[j, WW] = dw, 2.0 * dw, ww
            cs[j, MVW] = -(v_obs[i, 0] * wx + v_obs[i, 1] * wy + v_obs[i, 2] * wz)
            # exact time to collision of w (core.cones.time_to_collision)
            cs[j, TTCW] = ray_ttc(dot3(d[i], d[i]) - r2, dw, ww, ww > TINY * TINY)
    return cs


@kernel
def set_desired(cs, v_des) -> None:
    """Orient every cone's generatrix angle phi by v_des (3,) m/s: basis a1, a2."""
    n = cs.shape[0]
    u = np.ascontiguousarray(cs[:, U0:U0 + 3])
    rel = np.empty((n, 3))
    for j in range(n):
        for q in range(3):
            rel[j, q] = v_des[q] - cs[j, VO0 + q]
    a1, a2 = tangent_basis_k(u, rel)
    for j in range(n):
        for q in range(3):
            cs[j, A10 + q] = a1[j, q]
            cs[j, A20 + q] = a2[j, q]
