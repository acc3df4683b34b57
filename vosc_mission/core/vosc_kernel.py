"""Compiled kernel of the VOSC avoidance search (`core.vosc.avoid`), numba.

One call of `avoid_kernel` is one whole decision: escape / push-out / free tests, the
candidate generation of the VOSC boundaries (near generatrix, cap-circle intersections,
sampled boundary of the union, other speeds, dodges), the exact collision test with the
velocity-change model, and the least-bad choice. `core.vosc` documents the method; this
module holds the same steps as scalar loops over (candidate, cone) pairs, compiled once
per machine (cached on disk), so a decision costs microseconds instead of the hundreds of
~1 us numpy calls of a vectorised version. Velocity space ENU, m/s; distances m; times s;
angles rad.

The relevant cones are packed into one (T, NCOL) array `cs` (columns below) and the
scalars into `prm` (P_*): every helper takes (cs, prm). Cone subsets are index arrays.
"""

from __future__ import annotations

import math

import numpy as np

# Kernels keep the GIL (no nogil): a call lasts microseconds, and releasing it would let the MAVSDK
# threads take it, so getting it back could cost up to a switch interval (1 ms).
from vosc_mission.core.kernel_jit import kernel as _jit

TINY = 1e-12  # same as core.cones.TINY
INSIDE_TOL = 1e-9  # accepted cos^2(beta) - cos^2(alpha): this close counts as outside
BATCH_BUDGET = 12_000  # candidates x cones per batch
CASCADE = 8  # cones tested first against every candidate (see evaluate)
HALF_PI = 0.5 * math.pi
COS_CAP, SIN_CAP = math.cos(HALF_PI - 1e-9), math.sin(HALF_PI - 1e-9)  # half angle cap

# cone columns of cs; the ones the collision test reads come first (2-3 cache lines)
D0, MVD, VO0, OO, C, TOL = 0, 3, 4, 7, 8, 9  # d, -(v_obs.d), v_obs, |v_obs|^2, |d|^2-R~^2
W0, MVW, TTCW, WW, DW, DW2 = 10, 13, 14, 15, 16, 17  # w = v_now - v_obs and its terms
U0, A10, A20 = 18, 21, 24  # cone axis u, generatrix basis a1, a2 (set_desired)
DD, R2, RG2, TTC, CA, SA = 27, 28, 29, 30, 31, 32  # CA, SA: cos, sin padded half angle
NCOL = 33
# scalar slots of prm
P_PAD, P_HOR, P_RAMP, P_VN, P_AMAX, P_LAT = 0, 1, 2, 3, 6, 7
NPRM = 8

# modes returned by avoid_kernel
FREE, AVOID, SPEED, BRAKE, ESCAPE = 0, 1, 2, 3, 4

_R = math.sqrt(0.5)
DODGE = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0],
                  [0.0, 0.0, -1.0], [-_R, _R, 0.0], [-_R, -_R, 0.0], [-_R, 0.0, _R]])


@_jit
def _dot3(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_jit
def _norm3(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@_jit
def _row_norms(v):
    n = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        n[i] = math.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
    return n


@_jit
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


@_jit
def cap_intersections_k(m1, b1, m2, b2, speed):
    """Both intersections K (P, 2, 3) m/s of cap circles (axes m, angular radii b) on
    |v| = speed, and ok (P,); see core.vosc.cap_intersections (Eq. 27)."""
    p = m1.shape[0]
    k = np.zeros((p, 2, 3))
    ok = np.zeros(p, np.bool_)
    for i in range(p):
        g = min(max(_dot3(m1[i], m2[i]), -1.0), 1.0)
        sin2 = 1.0 - g * g
        good = sin2 > 1e-12
        if not good:
            sin2 = 1.0
        cb1, cb2 = math.cos(b1[i]), math.cos(b2[i])
        c1 = (cb1 - cb2 * g) / sin2
        c2 = (cb2 - cb1 * g) / sin2
        h2 = (1.0 - c1 * cb1 - c2 * cb2) / sin2
        good = good and h2 >= 0.0
        h = math.sqrt(h2) if good else 0.0
        a, b = m1[i], m2[i]
        nx = a[1] * b[2] - a[2] * b[1]
        ny = a[2] * b[0] - a[0] * b[2]
        nz = a[0] * b[1] - a[1] * b[0]
        for q in range(3):
            base = c1 * a[q] + c2 * b[q]
            nq = (nx, ny, nz)[q]
            k[i, 0, q] = speed * (base + h * nq)
            k[i, 1, q] = speed * (base - h * nq)
        ok[i] = good
    return k, ok


# -- cone set -------------------------------------------------------------------------------


@_jit
def _ray_ttc(c, b, a, moving) -> float:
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


@_jit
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
        t = _ray_ttc(dd - r * r, dx * rx + dy * ry + dz * rz, a, moving)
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


@_jit
def pack_cones(sel, d, dist, u, radius, v_obs, ttc, pad, horizon, ramp, v_now, max_accel,
               latency, spare):
    """(cs (T, NCOL), prm (NPRM,)) for the relevant cones, rows `sel` (T,) of the cone
    fields; see core.vosc for the model."""
    n = sel.shape[0]
    cs = np.zeros((n, NCOL))
    prm = np.zeros(NPRM)
    prm[P_PAD], prm[P_HOR], prm[P_RAMP] = pad, horizon, 1.0 if ramp else 0.0
    prm[P_VN:P_VN + 3] = v_now
    prm[P_AMAX], prm[P_LAT] = max_accel, latency
    cos_pad, sin_pad = math.cos(pad), math.sin(pad)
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
        cs[j, MVD] = -_dot3(v_obs[i], d[i])
        if ramp:
            wx, wy, wz = v_now[0] - v_obs[i, 0], v_now[1] - v_obs[i, 1], v_now[2] - v_obs[i, 2]
            cs[j, W0], cs[j, W0 + 1], cs[j, W0 + 2] = wx, wy, wz
            dw = d[i, 0] * wx + d[i, 1] * wy + d[i, 2] * wz
            ww = wx * wx + wy * wy + wz * wz
            cs[j, DW], cs[j, DW2], cs[j, WW] = dw, 2.0 * dw, ww
            cs[j, MVW] = -(v_obs[i, 0] * wx + v_obs[i, 1] * wy + v_obs[i, 2] * wz)
            # exact time to collision of w (core.cones.time_to_collision)
            cs[j, TTCW] = _ray_ttc(_dot3(d[i], d[i]) - r2, dw, ww, ww > TINY * TINY)
    return cs, prm


@_jit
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


@_jit
def _straight(cs, prm, j, vx, vy, vz, vv):
    """(hit, ttc s, g.d, |g|^2) of the exact cone test of candidate v (g = v - v_obs) from
    the current position alone (the paper's condition, no velocity change); vv = |v|^2."""
    b = vx * cs[j, D0] + vy * cs[j, D0 + 1] + vz * cs[j, D0 + 2] + cs[j, MVD]
    a = (vx * (-2.0 * cs[j, VO0]) + vy * (-2.0 * cs[j, VO0 + 1])
         + vz * (-2.0 * cs[j, VO0 + 2]) + vv + cs[j, OO])
    c = cs[j, C]
    horizon = prm[P_HOR]
    disc = b * b - a * c
    den = b + math.sqrt(max(disc, 0.0))
    hit = (b > 0.0) & (disc > cs[j, TOL] * a) & ((horizon == np.inf) | (c <= horizon * den))
    ttc = c / max(den, TINY) if hit else np.inf
    return hit, ttc, b, a


@_jit
def _pair(cs, prm, j, vx, vy, vz, vv, s4, want_ttc):
    """(hit, ttc s) of candidate v against cone j: the exact cone from the current
    position, then (velocity-change model) the split ramp polygon and the ray after it;
    see core.vosc for the geometry. vv = |v|^2, s4 = tau/4. (want_ttc: unused, the time
    is always exact.)"""
    hit, ttc, b, a = _straight(cs, prm, j, vx, vy, vz, vv)
    if prm[P_RAMP] == 0.0:
        return hit, ttc
    c = cs[j, C]
    tol = cs[j, TOL]
    horizon = prm[P_HOR]
    vw = vx * cs[j, W0] + vy * cs[j, W0 + 1] + vz * cs[j, W0 + 2] + cs[j, MVW]
    al = prm[P_LAT] + s4
    k = al + s4
    ttc_w = cs[j, TTCW]
    ww = cs[j, WW]
    q = (cs[j, DW] + b) - al * (ww + vw)
    e2 = (ww + a) + 2.0 * vw
    c1 = c - al * (cs[j, DW2] - al * ww)
    h = min(max(q, 0.0) / max(e2, TINY), s4)
    q2 = q + q
    near = (ttc_w < al) | (c1 - h * (q2 - h * e2) < 0.0)
    c_e = c1 - s4 * (q2 - s4 * e2)
    b_e = (b - al * vw) - s4 * (vw + a)
    disc_e = b_e * b_e - a * c_e
    t_e = k + max(c_e, 0.0) / max(b_e + math.sqrt(max(disc_e, 0.0)), TINY)
    far = ((b_e > 0.0) & (disc_e > tol * a) & (t_e <= horizon)) | (c_e <= 0.0)
    r = min(ttc_w, k) if near else (t_e if far else np.inf)
    return hit | near | far, min(ttc, r)


@_jit
def _cand_terms(prm, v, i):
    """(|v_i|^2, tau_i / 4) of candidate row i."""
    vv = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
    s4 = 0.0
    if prm[P_RAMP] != 0.0:
        dx = v[i, 0] - prm[P_VN]
        dy = v[i, 1] - prm[P_VN + 1]
        dz = v[i, 2] - prm[P_VN + 2]
        s4 = math.sqrt(dx * dx + dy * dy + dz * dz) * (0.25 / prm[P_AMAX])
    return vv, s4


@_jit
def scan(cs, prm, v):
    """(hit (T,), min ttc s) of one velocity v (3,) against every cone."""
    nt = cs.shape[0]
    hits = np.zeros(nt, np.bool_)
    worst = np.inf
    vv, s4 = _cand_terms(prm, v.reshape(1, 3), 0)
    for j in range(nt):
        h, t = _pair(cs, prm, j, v[0], v[1], v[2], vv, s4, True)
        hits[j] = h
        worst = min(worst, t)
    return hits, worst


@_jit
def hit_matrix(cs, prm, v):
    """(C, T) collision matrix of candidates v (C, 3) against every cone."""
    nc, nt = v.shape[0], cs.shape[0]
    out = np.zeros((nc, nt), np.bool_)
    for i in range(nc):
        vv, s4 = _cand_terms(prm, v, i)
        for j in range(nt):
            out[i, j] = _pair(cs, prm, j, v[i, 0], v[i, 1], v[i, 2], vv, s4, False)[0]
    return out


@_jit
def free_of(cs, prm, v, order):
    """(free (C,), ub (C,) s) for candidates v (C, 3): no cone blocks them; cones tried in
    `order` (likely blockers first), after the cone that blocked the previous candidate
    (candidates come in neighbouring runs); each candidate stops at its first hit, whose
    time bounds its time to collision from above (ub; inf where free)."""
    nc = v.shape[0]
    free = np.ones(nc, np.bool_)
    ub = np.full(nc, np.inf)
    last = -1  # the cone that blocked the previous candidate: neighbours share blockers
    for i in range(nc):
        vv, s4 = _cand_terms(prm, v, i)
        if last >= 0:
            h, t = _pair(cs, prm, last, v[i, 0], v[i, 1], v[i, 2], vv, s4, False)
            if h:
                free[i] = False
                ub[i] = t
                continue
        for j in order:
            h, t = _pair(cs, prm, j, v[i, 0], v[i, 1], v[i, 2], vv, s4, False)
            if h:
                free[i] = False
                ub[i] = t
                last = j
                break
    return free, ub


@_jit
def boundary(cs, prm, idx, cphi, sphi, root, speed, kfix):
    """Points (C, 3) where generatrix phi (given by cos, sin) of padded cone idx meets
    |v| = speed, and ok.

    root 0: the paper's lambda, 1: the smaller one. With the velocity-change model the cone
    is re-seen from the point reached after k s at v_now: kfix (C,) when not NaN, else the
    estimate latency + tau/2 overshot by 30 % + 20 ms (see core.vosc)."""
    nr = idx.shape[0]
    out = np.zeros((nr, 3))
    ok = np.zeros(nr, np.bool_)
    ramp = prm[P_RAMP] != 0.0
    lat, amax = prm[P_LAT], prm[P_AMAX]
    cos_pad, sin_pad = math.cos(prm[P_PAD]), math.sin(prm[P_PAD])
    for r in range(nr):
        j = idx[r]
        cp, sp = cphi[r], sphi[r]
        mx = cp * cs[j, A10] + sp * cs[j, A20]
        my = cp * cs[j, A10 + 1] + sp * cs[j, A20 + 1]
        mz = cp * cs[j, A10 + 2] + sp * cs[j, A20 + 2]
        sgn = 1.0 - 2.0 * root[r]
        s2 = speed[r] * speed[r]
        vox, voy, voz, vo2 = cs[j, VO0], cs[j, VO0 + 1], cs[j, VO0 + 2], cs[j, OO]
        fixed = ramp and not math.isnan(kfix[r])
        k = kfix[r]
        if not fixed:
            ca, sa = cs[j, CA], cs[j, SA]
            ex = ca * cs[j, U0] + sa * mx
            ey = ca * cs[j, U0 + 1] + sa * my
            ez = ca * cs[j, U0 + 2] + sa * mz
            ae = vox * ex + voy * ey + voz * ez
            disc = ae * ae - vo2 + s2
            lam = sgn * math.sqrt(max(disc, 0.0)) - ae
            px, py, pz = vox + lam * ex, voy + lam * ey, voz + lam * ez
            if not ramp:
                out[r, 0], out[r, 1], out[r, 2] = px, py, pz
                ok[r] = disc >= 0.0 and lam > 0.0
                continue
            dx, dy, dz = px - prm[P_VN], py - prm[P_VN + 1], pz - prm[P_VN + 2]
            k = 1.3 * lat + 0.02 + (0.65 / amax) * math.sqrt(dx * dx + dy * dy + dz * dz)
        dpx = cs[j, D0] - cs[j, W0] * k
        dpy = cs[j, D0 + 1] - cs[j, W0 + 1] * k
        dpz = cs[j, D0 + 2] - cs[j, W0 + 2] * k
        dist2 = dpx * dpx + dpy * dpy + dpz * dpz
        good = dist2 > cs[j, R2]
        dist2 = max(dist2, TINY)
        sd = math.sqrt(dist2)
        ux, uy, uz = dpx / sd, dpy / sd, dpz / sd
        # half angle asin(R_gen / |dp|) + pad, capped below pi/2, by its cos and sin
        sa0 = math.sqrt(min(cs[j, RG2] / dist2, 1.0))
        ca0 = math.sqrt(max(1.0 - sa0 * sa0, 0.0))
        ca = ca0 * cos_pad - sa0 * sin_pad
        sa = sa0 * cos_pad + ca0 * sin_pad
        if ca < COS_CAP:
            ca, sa = COS_CAP, SIN_CAP
        mu = mx * ux + my * uy + mz * uz
        nx, ny, nz = mx - mu * ux, my - mu * uy, mz - mu * uz
        n_n = math.sqrt(nx * nx + ny * ny + nz * nz)
        sa = sa / max(n_n, TINY)
        ex, ey, ez = ca * ux + sa * nx, ca * uy + sa * ny, ca * uz + sa * nz
        ae = vox * ex + voy * ey + voz * ez
        disc = ae * ae - vo2 + s2
        lam = sgn * math.sqrt(max(disc, 0.0)) - ae
        out[r, 0], out[r, 1], out[r, 2] = vox + lam * ex, voy + lam * ey, voz + lam * ez
        ok[r] = good and disc >= 0.0 and lam > 0.0
    return out, ok


# -- search state ---------------------------------------------------------------------------


@_jit
def _score1(v, worst, u0, vo0) -> float:
    """Least-bad score of one candidate v (3,) with time to collision `worst` (s): the
    largest time to collision first, then the smallest closing speed on the most urgent
    threat (an unavoidable contact)."""
    closing = (v[0] - vo0[0]) * u0[0] + (v[1] - vo0[1]) * u0[1] + (v[2] - vo0[2]) * u0[2]
    return min(worst, 1e3) - 0.1 * closing


@_jit
def exact_ttc(cs, prm, v, i, first, rest, rest_gap, rest_vo, rest_wsp) -> float:
    """Exact time to collision (s) of candidate row i of v over all cones.

    The `first` cones are always tested; a `rest` cone only while its lower bound on the
    reported time, L = (2/3)(|d| - R~) / max(|w|, |v| + |v_obs|), is below the minimum
    so far (no part of the ramp polygon reaches the cone earlier), so the answer is the
    full minimum."""
    vv, s4 = _cand_terms(prm, v, i)
    vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
    m = np.inf
    for j in first:
        m = min(m, _pair(cs, prm, j, vx, vy, vz, vv, s4, True)[1])
    sp = math.sqrt(vv)
    for q in range(rest.shape[0]):
        if (2.0 / 3.0) * rest_gap[q] / max(rest_wsp[q], sp + rest_vo[q]) < m:
            m = min(m, _pair(cs, prm, rest[q], vx, vy, vz, vv, s4, True)[1])
    return m


@_jit
def least_bad(cs, prm, pv, ub, first, rest, rest_gap, rest_vo, rest_wsp, u0, vo0):
    """(velocity (3,), its ttc s) of the best least-bad score among blocked candidates
    pv (C, 3) with upper bounds ub (C,) s on their time to collision (free_of).

    Branch and bound: the candidate with the best score bound is made exact until the
    best score is an exact one (the same answer as scoring every candidate exactly)."""
    n = pv.shape[0]
    if n == 0:
        return np.zeros(3), 0.0
    worst = ub.copy()
    score = np.empty(n)
    exact = np.zeros(n, np.bool_)
    for i in range(n):
        score[i] = _score1(pv[i], worst[i], u0, vo0)
    while True:
        i = int(np.argmax(score))
        if exact[i]:
            return pv[i].copy(), worst[i]
        worst[i] = exact_ttc(cs, prm, pv, i, first, rest, rest_gap, rest_vo, rest_wsp)
        score[i] = _score1(pv[i], worst[i], u0, vo0)
        exact[i] = True


# -- candidates ---------------------------------------------------------------------------


@_jit
def _cost(v, v_des, s_des, commit, v_now, s_now):
    """Deflection (rad) from v_des plus half the relative speed change, plus `commit` x
    the turn away from v_now (see core.vosc)."""
    n = _row_norms(v)
    out = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        if s_des <= 1e-6:
            out[i] = n[i]
            continue
        cosang = _dot3(v[i], v_des) / max(n[i] * s_des, TINY)
        ang = math.acos(min(max(cosang, -1.0), 1.0)) if n[i] > 1e-9 else HALF_PI
        out[i] = ang + 0.5 * abs(n[i] - s_des) / s_des
    if commit > 0.0 and s_now > 0.2:
        for i in range(v.shape[0]):
            cosn = _dot3(v[i], v_now) / max(n[i] * s_now, TINY)
            turn = math.acos(min(max(cosn, -1.0), 1.0)) if n[i] > 1e-9 else HALF_PI
            out[i] += commit * turn
    return out


@_jit
def evasive(cs, i, speed):
    """Dodges from cone i at `speed` (8, 3): back, sideways (4), back-sideways."""
    out = np.zeros((8, 3))
    for r in range(8):
        for q in range(3):
            out[r, q] = (speed * DODGE[r, 0] * cs[i, U0 + q] + speed * DODGE[r, 1] * cs[i, A10 + q]
                         + speed * DODGE[r, 2] * cs[i, A20 + q])
    return out


@_jit
def sample_grid(cs, gen, samples, speed):
    """(cone index, phi, cos phi, sin phi, root) rows: `samples` generatrices per
    generator; the second root only for cones whose apex lies outside the speed sphere
    (|v_obs| > speed)."""
    step = 2.0 * math.pi / samples
    base = np.arange(samples) * step
    cb, sb = np.cos(base), np.sin(base)
    n_fast = 0
    for g in gen:
        if cs[g, OO] > speed * speed:
            n_fast += 1
    n = (gen.shape[0] + n_fast) * samples
    idx = np.empty(n, np.int64)
    phi, cphi, sphi = np.empty(n), np.empty(n), np.empty(n)
    root = np.zeros(n, np.int64)
    r = 0
    for second in range(2):
        for g in gen:
            if second and not cs[g, OO] > speed * speed:
                continue
            for q in range(samples):
                idx[r], phi[r], cphi[r], sphi[r], root[r] = g, base[q], cb[q], sb[q], second
                r += 1
    return idx, phi, cphi, sphi, root


@_jit
def cap_candidates(cs, gen, s):
    """Intersections K (Eq. 27) of the cap circles of overlapping caps of the (at most 5)
    most urgent generators, (P*2, 3) m/s, caps on |v| = s from the padded cones."""
    g = min(gen.shape[0], 5)
    if g < 2:
        return np.zeros((0, 3))
    axis = np.zeros((g, 3))
    half = np.zeros(g)
    good = np.zeros(g, np.bool_)
    for a in range(g):
        j = gen[a]
        ca, sa = cs[j, CA], cs[j, SA]
        pts = np.zeros((2, 3))
        okp = True
        for side in range(2):
            sg = 1.0 if side == 0 else -1.0
            ex = ca * cs[j, U0] + sg * sa * cs[j, A10]
            ey = ca * cs[j, U0 + 1] + sg * sa * cs[j, A10 + 1]
            ez = ca * cs[j, U0 + 2] + sg * sa * cs[j, A10 + 2]
            ae = cs[j, VO0] * ex + cs[j, VO0 + 1] * ey + cs[j, VO0 + 2] * ez
            disc = ae * ae - cs[j, OO] + s * s
            lam = math.sqrt(max(disc, 0.0)) - ae
            okp = okp and disc >= 0.0 and lam > 0.0
            pts[side, 0] = cs[j, VO0] + lam * ex
            pts[side, 1] = cs[j, VO0 + 1] + lam * ey
            pts[side, 2] = cs[j, VO0 + 2] + lam * ez
        m = 0.5 * (pts[0] + pts[1])
        r = _norm3(m)
        good[a] = okp and r > TINY
        axis[a] = m / max(r, TINY)
        half[a] = math.acos(min(max(_dot3(pts[0], axis[a]) / max(s, TINY), -1.0), 1.0))
    n_pairs = 0
    pi = np.zeros(g * g, np.int64)
    pj = np.zeros(g * g, np.int64)
    for a in range(g):
        for b in range(a + 1, g):
            if good[a] and good[b] and _dot3(axis[a], axis[b]) > math.cos(half[a] + half[b]):
                pi[n_pairs], pj[n_pairs] = a, b
                n_pairs += 1
    if n_pairs == 0:
        return np.zeros((0, 3))
    pi, pj = pi[:n_pairs], pj[:n_pairs]
    k, ok = cap_intersections_k(axis[pi], half[pi], axis[pj], half[pj], s)
    n_ok = 0
    for q in range(n_pairs):
        n_ok += ok[q]
    out = np.zeros((2 * n_ok, 3))
    r = 0
    for q in range(n_pairs):
        if ok[q]:
            out[r] = k[q, 0]
            out[r + 1] = k[q, 1]
            r += 2
    return out


# -- the decision ---------------------------------------------------------------------------


@_jit
def _angle(a, b) -> float:
    na, nb = _norm3(a), _norm3(b)
    if na <= TINY or nb <= TINY:
        return 0.0
    return math.acos(min(max(_dot3(a, b) / (na * nb), -1.0), 1.0))


@_jit
def _escape(u, radius, dist, inside, max_speed):
    """Escape at max_speed along the summed contact normals weighted by penetration."""
    s = np.zeros(3)
    for j in range(u.shape[0]):
        if inside[j]:
            s += ((radius[j] - dist[j]) + 1e-3) * u[j]
    n = -s
    nn = _norm3(n)
    if nn <= 1e-9:  # symmetric pinch: deterministic tie-break, climb
        n[:] = 0.0
        n[2] = 1.0
        nn = 1.0
    return n * (max_speed / nn)


@_jit
def _weighted_sum(w, u):
    """sum_q w[q] u[q] (3,)."""
    out = np.zeros(3)
    for q in range(u.shape[0]):
        out += w[q] * u[q]
    return out


@_jit
def _push_out(v_des, u_all, vo_all, radius_all, dist_all, near, buffer, gain, max_speed):
    """v_des slid onto the tangent planes of near obstacles plus an outward push (m/s)."""
    sel = np.flatnonzero(near)
    u = u_all[sel]
    vo = vo_all[sel]
    speed = _norm3(v_des)
    closing = np.empty(sel.shape[0])
    for q in range(sel.shape[0]):
        closing[q] = _dot3(v_des - vo[q], u[q])
    v = v_des - _weighted_sum(np.maximum(closing, 0.0), u)
    if speed > 1e-6 and (closing > 0.0).any():
        n = _norm3(v)
        if n < 0.2 * speed:
            q0 = np.flatnonzero(closing > 0.0)[0]
            w1, _ = tangent_basis_k(u[q0:q0 + 1], (v_des - vo[q0]).reshape(1, 3))
            v = v + 0.2 * speed * w1[0]
            n = _norm3(v)
        v = v * (speed / max(n, 1e-9))
        back = np.empty(sel.shape[0])
        for q in range(sel.shape[0]):
            back[q] = _dot3(v - vo[q], u[q])
        v = v - _weighted_sum(np.maximum(back, 0.0), u)
    push = np.empty(sel.shape[0])
    for q in range(sel.shape[0]):
        push[q] = gain * (radius_all[sel[q]] + buffer - dist_all[sel[q]])
    v = v - _weighted_sum(np.maximum(push, 0.0), u)
    n = _norm3(v)
    return v * (max_speed / n) if n > max_speed else v


@_jit
def _clearly_free(v_des, d, dist, radius, v_obs, v_now, ramp, max_accel, latency) -> bool:
    """Cheap sufficient test that v_des passes every collision test (see core.vosc)."""
    k = 0.0
    if ramp:
        dvx, dvy, dvz = v_des[0] - v_now[0], v_des[1] - v_now[1], v_des[2] - v_now[2]
        k = latency + 0.5 * math.sqrt(dvx * dvx + dvy * dvy + dvz * dvz) / max_accel
    for j in range(d.shape[0]):
        vr = v_des - v_obs[j]
        b = _dot3(vr, d[j])
        a = _dot3(vr, vr)
        dd = dist[j] * dist[j]
        d_ca2 = dd - b * b / max(a, TINY) if b > 0.0 else dd
        reach = radius[j]
        if ramp:
            w = v_now - v_obs[j]
            reach = radius[j] + k * _norm3(w)
        if not d_ca2 > reach * reach:
            return False
    return True


@_jit
def _column(cs, rows, col):
    out = np.empty(rows.shape[0])
    for q in range(rows.shape[0]):
        out[q] = cs[rows[q], col]
    return out


@_jit
def _stable_order(x):
    return np.argsort(x, kind="mergesort")


@_jit
def avoid_kernel(v_des, d, dist, u, radius, v_obs, ttc, inside_all, in_range,
                 max_speed, horizon, samples, pad, max_generators, ramp, v_now, max_accel,
                 latency, buffer, push_gain, spare, commit, cascade_n, s_now):
    """One VOSC decision; returns (velocity (3,), mode, threats, deflection rad,
    feasible, min_ttc s, candidates evaluated). v_des is finite and within max_speed.
    Steps and preference order: see core.vosc.avoid."""
    v_des = v_des.copy()
    s_des = _norm3(v_des)
    n_all = d.shape[0]
    inside = inside_all & in_range
    if inside.any():
        v = _escape(u, radius, dist, inside, max_speed)
        return v, ESCAPE, int(inside.sum()), _angle(v_des, v), False, 0.0, 0
    near = in_range & (dist < radius + buffer)
    if near.any():
        v_des = _push_out(v_des, u, v_obs, radius, dist, near, buffer, push_gain, max_speed)
        s_des = _norm3(v_des)
    # free test (cheap, sufficient) over every cone, as the reference does
    if n_all == 0 or _clearly_free(v_des, d, dist, radius, v_obs, v_now, ramp, max_accel,
                                   latency):
        return v_des, FREE, 0, 0.0, True, np.inf, 0
    keep = np.zeros(n_all, np.bool_)
    for j in range(n_all):
        vo = math.sqrt(_dot3(v_obs[j], v_obs[j]))
        keep[j] = in_range[j] and (dist[j] - radius[j]) <= horizon * (max_speed + vo)
    sel = np.flatnonzero(keep)
    if sel.shape[0] == 0:
        return v_des, FREE, 0, 0.0, True, np.inf, 0
    cs, prm = pack_cones(sel, d, dist, u, radius, v_obs, ttc, pad,
                         horizon, ramp, v_now, max_accel, latency, spare)
    n_t = cs.shape[0]
    hits, ttc_des = scan(cs, prm, v_des)
    threats = np.flatnonzero(hits)
    if threats.shape[0] == 0:
        return v_des, FREE, 0, 0.0, True, ttc_des, 0
    n_thr = threats.shape[0]
    set_desired(cs, v_des)
    per_batch = max(48, BATCH_BUDGET // max(n_t, 1))
    max_generators = int(min(max_generators, max(2, per_batch // 12)))
    samples = int(min(samples, max(6, per_batch // (2 * max_generators))))
    gen = threats[_stable_order(_column(cs, threats, TTC))][:max_generators]
    u0 = cs[gen[0], U0:U0 + 3].copy()
    vo0 = cs[gen[0], VO0:VO0 + 3].copy()
    # Cone order: smallest lower bound on the reported time to collision first, L =
    # (2/3)(|d| - R~) / max(|w|, max_speed + |v_obs|). Free tests try the cones in this
    # order (likely blockers first); exact times test the first `cascade_n` always and
    # the rest only while L is below the minimum so far (exact_ttc).
    gap = np.empty(n_t)
    key = np.empty(n_t)
    vo_s = np.empty(n_t)
    wsp = np.zeros(n_t)
    for j in range(n_t):
        gap[j] = math.sqrt(cs[j, DD]) - math.sqrt(cs[j, R2])
        vo_s[j] = math.sqrt(cs[j, OO])
        if ramp:
            wsp[j] = math.sqrt(cs[j, WW])
        key[j] = gap[j] / max(wsp[j], max_speed + vo_s[j])
    order = _stable_order(key)
    if n_t > 2 * cascade_n:
        first, rest = order[:cascade_n], order[cascade_n:]
    else:
        first, rest = order, order[:0]
    rest_gap, rest_vo, rest_wsp = gap[rest], vo_s[rest], wsp[rest]
    n_eval = 0

    # 0. Contact during the reaction latency is certain: only the least bad of a few.
    certain = False
    if ramp:
        for t in threats:
            if cs[t, TTCW] < latency:
                certain = True
    if certain:
        few = 9 + (2 if s_des > 1e-6 else 0)
        cand = np.zeros((few, 3))
        cand[1:9] = evasive(cs, gen[0], max_speed)
        if s_des > 1e-6:
            cand[9] = 0.5 * v_des
            cand[10] = 1.0 * v_des
        free, ub0 = free_of(cs, prm, cand, order)
        n_eval += few
        best = _best(cand, free, v_des, s_des, commit, v_now, s_now)
        if best >= 0:
            v = cand[best].copy()
            mode = BRAKE if not (v != 0.0).any() else AVOID
            t = exact_ttc(cs, prm, cand, best, first, rest, rest_gap, rest_vo, rest_wsp)
            return v, mode, n_thr, _angle(v_des, v), True, t, n_eval
        v, t = least_bad(cs, prm, cand, ub0, first, rest, rest_gap, rest_vo, rest_wsp, u0,
                         vo0)
        return v, BRAKE, n_thr, _angle(v_des, v), False, t, n_eval
    # 1. One threat: the paper's point B (same speed, near generatrix).
    vb = np.zeros((0, 3))
    ub_b = np.zeros(0)
    if s_des > 1e-6 and n_thr == 1:
        pb, okb = boundary(cs, prm, threats[:1], np.ones(1), np.zeros(1), np.zeros(1, np.int64),
                           np.array([s_des]), np.full(1, np.nan))
        if okb[0]:
            vb = pb
            n_eval += 1
            fb, ub_b = free_of(cs, prm, vb, order)
            if fb[0]:
                t = exact_ttc(cs, prm, vb, 0, first, rest, rest_gap, rest_vo, rest_wsp)
                return vb[0].copy(), AVOID, n_thr, _angle(v_des, vb[0]), True, t, n_eval
    # 2. The rest by class, each generated only when the ones before hold nothing safe:
    #    1 same speed (`samples` generatrices of every generator's exact boundary, then
    #    the cap-circle intersections K, Eq. 27), 2 the same generatrices with a sweep of
    #    the velocity-change time k, 3 (step 3 below) generatrices of the cones blocking
    #    the candidates nearest v_des, 4 other speeds, standing still, dodges, v_des
    #    scaled. Within a class the least cost wins; a boundary sample is then refined.
    has_speed = s_des > 1e-6
    step = 2.0 * math.pi / samples
    nan1 = np.full(1, np.nan)
    if has_speed:
        g1, p1, cp1, sp1, r1 = sample_grid(cs, gen, samples, s_des)
        n1 = g1.shape[0]
        v1, ok1 = boundary(cs, prm, g1, cp1, sp1, r1, np.full(n1, s_des), np.full(n1, np.nan))
        keep1 = np.flatnonzero(ok1)
        vk = cap_candidates(cs, gen, s_des)
        c1 = np.concatenate((v1[keep1], vk))
        n_eval += c1.shape[0]
        f1, ub1 = free_of(cs, prm, c1, order)
        best = _best(c1, f1, v_des, s_des, commit, v_now, s_now)
        if best >= keep1.shape[0]:  # a cap intersection K
            v = c1[best].copy()
            t = exact_ttc(cs, prm, c1, best, first, rest, rest_gap, rest_vo, rest_wsp)
            return v, AVOID, n_thr, _angle(v_des, v), True, t, n_eval
        if best >= 0:
            r = keep1[best]
            v, t, n_add = _refine(cs, prm, c1, best, g1[r], p1[r], r1[r], nan1, step, s_des,
                                  v_des, commit, v_now, s_now, order, first, rest, rest_gap,
                                  rest_vo, rest_wsp)
            return v, AVOID, n_thr, _angle(v_des, v), True, t, n_eval + n_add
        c2 = np.zeros((0, 3))
        ub2 = np.zeros(0)
        if ramp:
            tau_max = (s_des + s_now) / max_accel
            i2 = np.concatenate((g1, g1))
            p2 = np.concatenate((p1, p1))
            r2 = np.concatenate((r1, r1))
            k2 = np.empty(2 * n1)
            k2[:n1] = latency + 0.5 * tau_max * 0.5
            k2[n1:] = latency + 0.5 * tau_max * 1.0
            v2, ok2 = boundary(cs, prm, i2, np.concatenate((cp1, cp1)),
                               np.concatenate((sp1, sp1)), r2, np.full(2 * n1, s_des), k2)
            keep2 = np.flatnonzero(ok2)
            c2 = np.ascontiguousarray(v2[keep2])
            n_eval += c2.shape[0]
            f2, ub2 = free_of(cs, prm, c2, order)
            best = _best(c2, f2, v_des, s_des, commit, v_now, s_now)
            if best >= 0:
                r = keep2[best]
                v, t, n_add = _refine(cs, prm, c2, best, i2[r], p2[r], r2[r], k2[r:r + 1],
                                      step, s_des, v_des, commit, v_now, s_now, order, first,
                                      rest, rest_gap, rest_vo, rest_wsp)
                return v, AVOID, n_thr, _angle(v_des, v), True, t, n_eval + n_add
    else:
        c1 = c2 = np.zeros((0, 3))
        ub1 = ub2 = np.zeros(0)
    # 3. Same speed, once more with the cones that block the candidates nearest v_des.
    c5 = np.zeros((0, 3))
    ub5 = np.zeros(0)
    if has_speed and gen.shape[0] < max_generators:
        near_rows = np.concatenate((_nearest_rows(c1, v_des, 8),
                                    c1.shape[0] + _nearest_rows(c2, v_des, 8)))
        near_v = np.concatenate((c1, c2))[near_rows]
        new = np.zeros(0, np.int64)
        if near_rows.shape[0]:
            hm = hit_matrix(cs, prm, np.ascontiguousarray(near_v))
            blockers = np.zeros(n_t, np.bool_)
            for q in range(hm.shape[0]):
                blockers |= hm[q]
            blockers[gen] = False
            new = np.flatnonzero(blockers)
        if new.shape[0]:
            urgent = new[_stable_order(_column(cs, new, TTC))][:max_generators - gen.shape[0]]
            g5, p5, cp5, sp5, r5 = sample_grid(cs, urgent, samples, s_des)
            v5, ok5 = boundary(cs, prm, g5, cp5, sp5, r5, np.full(g5.shape[0], s_des),
                               np.full(g5.shape[0], np.nan))
            keep5 = np.flatnonzero(ok5)
            if gen.shape[0] < 5:
                vk5 = cap_candidates(cs, np.concatenate((gen, urgent)), s_des)
            else:
                vk5 = np.zeros((0, 3))
            c5 = np.concatenate((v5[keep5], vk5))
            n_eval += c5.shape[0]
            f5, ub5 = free_of(cs, prm, c5, order)
            best = _best(c5, f5, v_des, s_des, commit, v_now, s_now)
            if best >= keep5.shape[0]:
                v = c5[best].copy()
                t = exact_ttc(cs, prm, c5, best, first, rest, rest_gap, rest_vo, rest_wsp)
                return v, AVOID, n_thr, _angle(v_des, v), True, t, n_eval
            if best >= 0:
                r = keep5[best]
                v, t, n_add = _refine(cs, prm, c5, best, g5[r], p5[r], r5[r], nan1, step,
                                      s_des, v_des, commit, v_now, s_now, order, first, rest,
                                      rest_gap, rest_vo, rest_wsp)
                return v, AVOID, n_thr, _angle(v_des, v), True, t, n_eval + n_add
    # 4. Other speeds (closest to v_des wins), standing still, dodges, v_des scaled.
    if has_speed:
        sp_list = np.array([0.75 * s_des, 0.5 * s_des, 0.25 * s_des,
                            s_des + (max_speed - s_des) * 0.5,
                            s_des + (max_speed - s_des) * 1.0])
    else:
        sp_list = max_speed * np.array([0.25, 0.5, 0.75, 1.0])
    sp_ok = np.zeros(sp_list.shape[0], np.bool_)
    for q in range(sp_list.shape[0]):
        x = sp_list[q]
        sp_ok[q] = x > 1e-3 and x <= max_speed + 1e-12 and abs(x - s_des) > 1e-6
    speeds = np.unique(sp_list[sp_ok])
    n_sp = speeds.shape[0]
    speed_top = max(speeds.max(), s_des) if n_sp else s_des
    n_g = int(min(4, gen.shape[0], max(1, per_batch // (n_sp * 8 + 1))))
    n_s = int(max(4, min(8, per_batch // max(1, n_sp * n_g))))
    g4, _, cp4, sp4, r4 = sample_grid(cs, gen[:n_g], n_s, speed_top)
    n4 = g4.shape[0] * n_sp
    i4 = np.empty(n4, np.int64)
    c4r, s4r = np.empty(n4), np.empty(n4)
    r4r = np.empty(n4, np.int64)
    sp4r = np.empty(n4)
    r = 0
    for a in range(g4.shape[0]):
        for q in range(n_sp):
            i4[r], c4r[r], s4r[r], r4r[r], sp4r[r] = g4[a], cp4[a], sp4[a], r4[a], speeds[q]
            r += 1
    v4, ok4 = boundary(cs, prm, i4, c4r, s4r, r4r, sp4r, np.full(n4, np.nan))
    keep4 = np.flatnonzero(ok4)
    n_extra = 9 + (n_sp if has_speed else 0)
    c4 = np.zeros((keep4.shape[0] + n_extra, 3))
    c4[:keep4.shape[0]] = v4[keep4]
    lo = keep4.shape[0]
    c4[lo + 1:lo + 9] = evasive(cs, gen[0], max_speed)
    if has_speed:
        for q in range(n_sp):
            c4[lo + 9 + q] = (speeds[q] / s_des) * v_des
    n_eval += c4.shape[0]
    f4, ub4 = free_of(cs, prm, c4, order)
    best = _best(c4, f4, v_des, s_des, commit, v_now, s_now)
    if best >= 0:
        v = c4[best].copy()
        mode = BRAKE if _norm3(v) == 0.0 else SPEED
        t = exact_ttc(cs, prm, c4, best, first, rest, rest_gap, rest_vo, rest_wsp)
        return v, mode, n_thr, _angle(v_des, v), True, t, n_eval
    # 5. Nothing safe: the least bad candidate seen (largest time to collision).
    pool = np.concatenate((vb, c1, c2, c4, c5))
    ub = np.concatenate((ub_b, ub1, ub2, ub4, ub5))
    v, t = least_bad(cs, prm, pool, ub, first, rest, rest_gap, rest_vo, rest_wsp, u0, vo0)
    return v, BRAKE, n_thr, _angle(v_des, v), False, t, n_eval


# slots of decide_kernel's parameter vector (core.vosc.decide_params builds it)
(K_SURPRISE, K_EXTRA, K_Z, K_HOR, K_RANGE, K_AMAX, K_LAT, K_FLOOR, K_CRUISE, K_CAP,
 K_VMAX, K_SAMPLES, K_PAD, K_NGEN, K_BUFFER, K_PUSH, K_SPARE, K_COMMIT, K_CASCADE) = range(19)
NK = 19


@_jit
def _clip_norm(v, limit):
    """v (3,) scaled down to norm <= limit; zeros when not finite (core.guidance.clip_norm)."""
    n = _norm3(v)
    if not math.isfinite(n):
        return np.zeros(3)
    return v * (limit / n) if n > limit else v.copy()


@_jit
def decide_kernel(p, v_ref, v_now, pos, vel, rad, cov, has_cov, n_sensed, cone_range, kp):
    """One planner decision from the tracks (VoscPlanner.plan): inflate the radii by
    the SURPRISE share of each obstacle's speed, cap the reference velocity v_ref (3,)
    m/s at the sensing-limited speed of the first n_sensed obstacles (the rest are
    virtual spheres), build the relative cones for that velocity (obstacles beyond
    cone_range m are never threats) and run the VOSC search (avoid_kernel) from the
    current velocity v_now. kp: the parameter vector (K_* slots, core.vosc.decide_params).

    Returns (capped v_ref, sensing-limited speed m/s, velocity (3,), mode, threats,
    deflection rad, feasible, min_ttc s, candidates evaluated)."""
    n = pos.shape[0]
    surprise = kp[K_SURPRISE]
    rad_s = rad.copy()
    if surprise > 0.0:
        for i in range(n):  # |v_obs| summed as np.einsum sums a 3-row
            rad_s[i] = rad[i] + surprise * math.sqrt(
                (vel[i, 0] * vel[i, 0] + vel[i, 2] * vel[i, 2]) + vel[i, 1] * vel[i, 1])
    # sensing-limited speed (core.guidance.sensing_speed_limit of the largest radius)
    r = kp[K_EXTRA]
    top = -np.inf
    for i in range(min(n_sensed, n)):
        if math.isfinite(rad_s[i]):
            top = max(top, rad_s[i])
    if top > -np.inf:
        r += max(top, 0.0)
    amax, lat, cruise = kp[K_AMAX], kp[K_LAT], kp[K_CRUISE]
    d_free = kp[K_RANGE] - r
    v_safe = 0.0
    if d_free > 0.0 and amax > 0.0:
        al = amax * max(lat, 0.0)
        v_safe = math.sqrt(al * al + 2.0 * amax * d_free) - al
    v_safe = min(max(v_safe, kp[K_FLOOR]), cruise)
    v_ref = _clip_norm(v_ref, v_safe) if kp[K_CAP] != 0.0 else v_ref.copy()
    horizon = kp[K_HOR]
    d, dist, u, radius, _v_rel, _alpha, _beta, ttc, inside, in_range, _app, _thr = (
        relative_cones_k(p, v_ref, pos, vel, rad_s, cov, has_cov, kp[K_EXTRA], kp[K_Z],
                         cone_range, horizon, False))
    # core.vosc.avoid's input handling: v_des finite and within max_speed
    max_speed = kp[K_VMAX]
    v_des = v_ref.copy()
    s_des = _norm3(v_des)
    if not math.isfinite(s_des):
        v_des, s_des = np.zeros(3), 0.0
    if s_des > max_speed:
        v_des = v_des * (max_speed / s_des)
    ramp = math.isfinite(amax) and amax > 0.0
    v, mode, threats, deflection, feasible, min_ttc, n_cand = avoid_kernel(
        v_des, d, dist, u, radius, vel, ttc, inside, in_range, max_speed, horizon,
        int(kp[K_SAMPLES]), kp[K_PAD], int(kp[K_NGEN]), ramp, v_now,
        amax if ramp else 1.0, lat, kp[K_BUFFER], kp[K_PUSH], kp[K_SPARE], kp[K_COMMIT],
        int(kp[K_CASCADE]), _norm3(v_now))
    return v_ref, v_safe, v, mode, threats, deflection, feasible, min_ttc, n_cand


@_jit
def _best(v, free, v_des, s_des, commit, v_now, s_now) -> int:
    """Row of the free candidate of least cost (first on ties), -1 if none is free."""
    if not free.any():
        return -1
    cost = _cost(v, v_des, s_des, commit, v_now, s_now)
    best, c_best = -1, np.inf
    for i in range(v.shape[0]):
        if free[i] and (best < 0 or cost[i] < c_best):
            best, c_best = i, cost[i]
    return best


@_jit
def _nearest_rows(v, v_des, n):
    """Rows of the n candidates v (C, 3) nearest to v_des (stable order)."""
    dist = np.empty(v.shape[0])
    for q in range(v.shape[0]):
        dist[q] = math.sqrt((v[q, 0] - v_des[0]) ** 2 + (v[q, 1] - v_des[1]) ** 2
                            + (v[q, 2] - v_des[2]) ** 2)
    return _stable_order(dist)[:n]


@_jit
def _refine(cs, prm, cand, i, idx, phi, root, kk, step, s_des, v_des, commit, v_now,
            s_now, order, first, rest, rest_gap, rest_vo, rest_wsp):
    """Boundary sample row i of cand (generatrix phi of cone idx, root, velocity-change
    time kk (1,) or NaN) against a 9-point finer grid of phi; the cheapest free one wins.
    Returns (velocity (3,), its ttc s, candidates evaluated)."""
    c0 = _cost(cand[i:i + 1], v_des, s_des, commit, v_now, s_now)[0]
    phis = phi + np.linspace(-step, step, 9)
    vf, okf = boundary(cs, prm, np.full(9, idx), np.cos(phis), np.sin(phis),
                       np.full(9, root), np.full(9, s_des), np.full(9, kk[0]))
    keep = np.flatnonzero(okf)
    if keep.shape[0]:
        vf = np.ascontiguousarray(vf[keep])
        j = _best(vf, free_of(cs, prm, vf, order)[0], v_des, s_des, commit, v_now, s_now)
        if j >= 0 and _cost(vf[j:j + 1], v_des, s_des, commit, v_now, s_now)[0] < c0:
            t = exact_ttc(cs, prm, vf, j, first, rest, rest_gap, rest_vo, rest_wsp)
            return vf[j].copy(), t, keep.shape[0]
    t = exact_ttc(cs, prm, cand, i, first, rest, rest_gap, rest_vo, rest_wsp)
    return cand[i].copy(), t, keep.shape[0]
