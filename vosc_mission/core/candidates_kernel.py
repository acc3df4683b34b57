"""The candidate velocities of the compiled VOSC search (paper Sec. III-A): points of the
spherical-crown boundaries on the speed sphere (the near generatrix point B of one cone,
Eqs. 11-17; sampled generatrices of every cone), the cap-circle intersections K of two
cones (Eqs. 23-27), dodges, and the cost that ranks them. Velocity space ENU, m/s; rad.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.collision_kernel import exact_ttc, free_of
from vosc_mission.core.kernel_jit import kernel
from vosc_mission.core.vosc_params_kernel import (
    A10,
    A20,
    CA,
    CAP_GENERATORS,
    COS_CAP,
    D0,
    DODGE,
    HALF_PI,
    OO,
    R2,
    REFINE_POINTS,
    RESEE_LATENCY,
    RESEE_RAMP,
    RESEE_S,
    RG2,
    SA,
    SIN_CAP,
    SLOW,
    TINY,
    TURN_MIN_SPEED,
    U0,
    VO0,
    W0,
    dot3,
    norm3,
    row_norms,
    stable_order,
)


@kernel
def boundary(cs, prm, mo, idx, cphi, sphi, root, speed, kfix):
    """Points (C, 3) where generatrix phi (given by cos, sin) of padded cone idx meets
    |v| = speed (the spherical crown's boundary, Eqs. 12-16: v = v_obs + lambda e with
    e = cos(alpha) u + sin(alpha) (cos(phi) a1 + sin(phi) a2)), and ok.

    root 0: the paper's lambda (Eq. 16), 1: the smaller one. With the velocity-change
    model the cone is re-seen from the point reached after k s at v_now: kfix (C,) when not
    NaN, else the estimate latency + tau/2 overshot by 30 % + 20 ms (RESEE_*)."""
    nr = idx.shape[0]
    out = np.zeros((nr, 3))
    ok = np.zeros(nr, np.bool_)
    ramp = mo.ramp
    lat, amax = prm.latency, prm.max_accel
    cos_pad, sin_pad = math.cos(prm.pad), math.sin(prm.pad)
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
            dx, dy, dz = px - mo.v_now[0], py - mo.v_now[1], pz - mo.v_now[2]
            k = (RESEE_LATENCY * lat + RESEE_S
                 + (RESEE_RAMP / amax) * math.sqrt(dx * dx + dy * dy + dz * dz))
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


@kernel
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


@kernel
def cap_intersections_k(m1, b1, m2, b2, speed):
    """Both intersections K (P, 2, 3) m/s of cap circles (axes m, angular radii b) on
    |v| = speed, and ok (P,) (Eq. 27); ok is false for coaxial caps or circles that do
    not meet. core.vosc.cap_intersections is its Python entry."""
    p = m1.shape[0]
    k = np.zeros((p, 2, 3))
    ok = np.zeros(p, np.bool_)
    for i in range(p):
        g = min(max(dot3(m1[i], m2[i]), -1.0), 1.0)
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


@kernel
def cap_candidates(cs, gen, s):
    """Intersections K (Eq. 27) of the cap circles of overlapping caps of the (at most
    CAP_GENERATORS) most urgent generators, (P*2, 3) m/s. Each cap is the spherical crown
    of a padded cone on |v| = s (Eqs. 23-26): its axis AM through the midpoint M of the
    near and far in-plane generatrix points B and C, its angular radius angle(B, A, M)."""
    g = min(gen.shape[0], CAP_GENERATORS)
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
        r = norm3(m)
        good[a] = okp and r > TINY
        axis[a] = m / max(r, TINY)
        half[a] = math.acos(min(max(dot3(pts[0], axis[a]) / max(s, TINY), -1.0), 1.0))
    n_pairs = 0
    pi = np.zeros(g * g, np.int64)
    pj = np.zeros(g * g, np.int64)
    for a in range(g):
        for b in range(a + 1, g):
            if good[a] and good[b] and dot3(axis[a], axis[b]) > math.cos(half[a] + half[b]):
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


@kernel
def dodges(cs, i, speed):
    """Dodges from cone i at `speed` (8, 3): back, sideways (4), back-sideways."""
    out = np.zeros((8, 3))
    for r in range(8):
        for q in range(3):
            out[r, q] = (speed * DODGE[r, 0] * cs[i, U0 + q] + speed * DODGE[r, 1] * cs[i, A10 + q]
                         + speed * DODGE[r, 2] * cs[i, A20 + q])
    return out


@kernel
def cost(v, v_des, s_des, commit, v_now, s_now):
    """Cost (C,) of candidates v (C, 3): deflection (rad) from v_des plus half the relative
    speed change, plus `commit` x the turn away from v_now (standing still costs 90 deg)."""
    n = row_norms(v)
    out = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        if s_des <= SLOW:
            out[i] = n[i]
            continue
        cosang = dot3(v[i], v_des) / max(n[i] * s_des, TINY)
        ang = math.acos(min(max(cosang, -1.0), 1.0)) if n[i] > 1e-9 else HALF_PI
        out[i] = ang + 0.5 * abs(n[i] - s_des) / s_des
    if commit > 0.0 and s_now > TURN_MIN_SPEED:
        for i in range(v.shape[0]):
            cosn = dot3(v[i], v_now) / max(n[i] * s_now, TINY)
            turn = math.acos(min(max(cosn, -1.0), 1.0)) if n[i] > 1e-9 else HALF_PI
            out[i] += commit * turn
    return out


@kernel
def cheapest_free(v, free, v_des, s_des, prm, mo) -> int:
    """Row of the free candidate of least cost (first on ties), -1 if none is free."""
    if not free.any():
        return -1
    c = cost(v, v_des, s_des, prm.commit, mo.v_now, mo.s_now)
    best, c_best = -1, np.inf
    for i in range(v.shape[0]):
        if free[i] and (best < 0 or c[i] < c_best):
            best, c_best = i, c[i]
    return best


@kernel
def nearest_rows(v, v_des, n):
    """Rows of the n candidates v (C, 3) nearest to v_des (stable order)."""
    dist = np.empty(v.shape[0])
    for q in range(v.shape[0]):
        dist[q] = math.sqrt((v[q, 0] - v_des[0]) ** 2 + (v[q, 1] - v_des[1]) ** 2
                            + (v[q, 2] - v_des[2]) ** 2)
    return stable_order(dist)[:n]


@kernel
def refine(cs, prm, mo, order, cand, i, idx, phi, root, kk, step, s_des, v_des):
    """Boundary sample row i of cand (generatrix phi of cone idx, root, velocity-change
    time kk (1,) or NaN) against a REFINE_POINTS finer grid of phi within one sample
    step (rad); the cheapest free one wins. Returns (velocity (3,), its ttc s,
    candidates evaluated)."""
    c0 = cost(cand[i:i + 1], v_des, s_des, prm.commit, mo.v_now, mo.s_now)[0]
    n = REFINE_POINTS
    phis = phi + np.linspace(-step, step, n)
    vf, okf = boundary(cs, prm, mo, np.full(n, idx), np.cos(phis), np.sin(phis),
                       np.full(n, root), np.full(n, s_des), np.full(n, kk[0]))
    keep = np.flatnonzero(okf)
    if keep.shape[0]:
        vf = np.ascontiguousarray(vf[keep])
        j = cheapest_free(vf, free_of(cs, prm, mo, vf, order.all)[0], v_des, s_des, prm, mo)
        if j >= 0 and cost(vf[j:j + 1], v_des, s_des, prm.commit, mo.v_now, mo.s_now)[0] < c0:
            t = exact_ttc(cs, prm, mo, vf, j, order)
            return vf[j].copy(), t, keep.shape[0]
    t = exact_ttc(cs, prm, mo, cand, i, order)
    return cand[i].copy(), t, keep.shape[0]
