"""The exact collision test of the compiled VOSC search, with the velocity-change model,
and the least-bad choice when no candidate is safe.

A candidate velocity v collides with cone j (paper Eq. 10, the ray p + (v - v_obs) t
meets the inflated sphere within the horizon) or, with the velocity-change model, while
the vehicle keeps v_now for the latency and ramps to v at max_accel (the ramp is a
quadratic Bezier in the relative frame, split once and tested by its control polygon;
the flight after it by the exact ray test). See core.vosc.avoid. Velocity space ENU, m/s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from vosc_mission.core.kernel_jit import kernel
from vosc_mission.core.vosc_params_kernel import (
    CLOSING_WEIGHT,
    D0,
    DD,
    DW,
    DW2,
    MISS_WEIGHT,
    MVD,
    MVW,
    OO,
    R2,
    SCORE_TTC_CAP,
    TINY,
    TOL,
    TTCW,
    U0,
    VO0,
    W0,
    WW,
    C,
    stable_order,
)


class ConeOrder(NamedTuple):
    """The cones in the order the tests try them: `all` (T,) by the smallest lower bound on
    the reported time to collision L = (2/3)(|d| - R~) / max(|w|, max_speed + |v_obs|)
    (likely blockers first); exact times always test `first` and the `rest` only while
    their L (from rest_gap = |d| - R~ m, rest_vo = |v_obs| and rest_wsp = |w| m/s) is below
    the minimum so far."""

    all: np.ndarray
    first: np.ndarray
    rest: np.ndarray
    rest_gap: np.ndarray
    rest_vo: np.ndarray
    rest_wsp: np.ndarray


@kernel
def cone_order(cs, prm, mo):
    """The ConeOrder of the cone table cs: with more than 2 x prm.cascade cones the first
    prm.cascade are always tested, the rest by their bound (no cascade otherwise)."""
    n_t = cs.shape[0]
    gap = np.empty(n_t)
    key = np.empty(n_t)
    vo_s = np.empty(n_t)
    wsp = np.zeros(n_t)
    for j in range(n_t):
        gap[j] = math.sqrt(cs[j, DD]) - math.sqrt(cs[j, R2])
        vo_s[j] = math.sqrt(cs[j, OO])
        if mo.ramp:
            wsp[j] = math.sqrt(cs[j, WW])
        key[j] = gap[j] / max(wsp[j], prm.max_speed + vo_s[j])
    order = stable_order(key)
    cascade_n = prm.cascade
    if n_t > 2 * cascade_n:
        first, rest = order[:cascade_n], order[cascade_n:]
    else:
        first, rest = order, order[:0]
    return ConeOrder(order, first, rest, gap[rest], vo_s[rest], wsp[rest])


@kernel
def straight_test(cs, prm, j, vx, vy, vz, vv):
    """(hit, ttc s, g.d, |g|^2) of the exact cone test of candidate v (g = v - v_obs) from
    the current position alone (the paper's condition, no velocity change); vv = |v|^2."""
    b = vx * cs[j, D0] + vy * cs[j, D0 + 1] + vz * cs[j, D0 + 2] + cs[j, MVD]
    a = (vx * (-2.0 * cs[j, VO0]) + vy * (-2.0 * cs[j, VO0 + 1])
         + vz * (-2.0 * cs[j, VO0 + 2]) + vv + cs[j, OO])
    c = cs[j, C]
    horizon = prm.horizon
    disc = b * b - a * c
    den = b + math.sqrt(max(disc, 0.0))
    hit = (b > 0.0) & (disc > cs[j, TOL] * a) & ((horizon == np.inf) | (c <= horizon * den))
    ttc = c / max(den, TINY) if hit else np.inf
    return hit, ttc, b, a


@kernel
def pair_test(cs, prm, mo, j, vx, vy, vz, vv, s4):
    """(hit, ttc s) of candidate v against cone j: the exact cone from the current
    position, then (velocity-change model) the split ramp polygon and the ray after it;
    see core.vosc.avoid for the geometry. vv = |v|^2, s4 = tau/4."""
    hit, ttc, b, a = straight_test(cs, prm, j, vx, vy, vz, vv)
    if not mo.ramp:
        return hit, ttc
    c = cs[j, C]
    tol = cs[j, TOL]
    horizon = prm.horizon
    vw = vx * cs[j, W0] + vy * cs[j, W0 + 1] + vz * cs[j, W0 + 2] + cs[j, MVW]
    al = prm.latency + s4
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


@kernel
def box_scale(prm, vx, vy, vz) -> float:
    """The factor (<= 1) that scales the velocity (vx, vy, vz) m/s into the autopilot's
    box, direction kept (envelope.into_box): horizontal, up and down speed bounds."""
    scale = 1.0
    h = math.sqrt(vx * vx + vy * vy)
    if h > prm.max_xy:
        scale = prm.max_xy / h
    if vz > prm.max_up:
        scale = min(scale, prm.max_up / vz)
    elif -vz > prm.max_down:
        scale = min(scale, prm.max_down / -vz)
    return scale


@kernel
def into_box(prm, v):
    """v (3,) m/s as the autopilot flies it: scaled into the box (a new array)."""
    return v * box_scale(prm, v[0], v[1], v[2])


@kernel
def candidate_terms(prm, mo, v, i):
    """(vx, vy, vz, |v|^2, tau / 4) of candidate row i as the autopilot flies it (scaled
    into its box): tau = |v - v_now| / max_accel (s) is the velocity change's duration
    (0 without the velocity-change model)."""
    k = box_scale(prm, v[i, 0], v[i, 1], v[i, 2])
    vx, vy, vz = v[i, 0] * k, v[i, 1] * k, v[i, 2] * k
    vv = vx * vx + vy * vy + vz * vz
    s4 = 0.0
    if mo.ramp:
        dx = vx - mo.v_now[0]
        dy = vy - mo.v_now[1]
        dz = vz - mo.v_now[2]
        s4 = math.sqrt(dx * dx + dy * dy + dz * dz) * (0.25 / prm.max_accel)
    return vx, vy, vz, vv, s4


@kernel
def scan(cs, prm, mo, v):
    """(hit (T,), min ttc s) of one velocity v (3,) against every cone."""
    nt = cs.shape[0]
    hits = np.zeros(nt, np.bool_)
    worst = np.inf
    vx, vy, vz, vv, s4 = candidate_terms(prm, mo, v.reshape(1, 3), 0)
    for j in range(nt):
        h, t = pair_test(cs, prm, mo, j, vx, vy, vz, vv, s4)
        hits[j] = h
        worst = min(worst, t)
    return hits, worst


@kernel
def hit_matrix(cs, prm, mo, v):
    """(C, T) collision matrix of candidates v (C, 3) against every cone."""
    nc, nt = v.shape[0], cs.shape[0]
    out = np.zeros((nc, nt), np.bool_)
    for i in range(nc):
        vx, vy, vz, vv, s4 = candidate_terms(prm, mo, v, i)
        for j in range(nt):
            out[i, j] = pair_test(cs, prm, mo, j, vx, vy, vz, vv, s4)[0]
    return out


@kernel
def free_of(cs, prm, mo, v, order):
    """(free (C,), ub (C,) s) for candidates v (C, 3): no cone blocks them; cones tried in
    `order` (likely blockers first), after the cone that blocked the previous candidate
    (candidates come in neighbouring runs); each candidate stops at its first hit, whose
    time bounds its time to collision from above (ub; inf where free)."""
    nc = v.shape[0]
    free = np.ones(nc, np.bool_)
    ub = np.full(nc, np.inf)
    last = -1  # the cone that blocked the previous candidate: neighbours share blockers
    for i in range(nc):
        vx, vy, vz, vv, s4 = candidate_terms(prm, mo, v, i)
        if last >= 0:
            h, t = pair_test(cs, prm, mo, last, vx, vy, vz, vv, s4)
            if h:
                free[i] = False
                ub[i] = t
                continue
        for j in order:
            h, t = pair_test(cs, prm, mo, j, vx, vy, vz, vv, s4)
            if h:
                free[i] = False
                ub[i] = t
                last = j
                break
    return free, ub


@kernel
def urgent_miss(cs, prm, mo, j, vx, vy, vz) -> float:
    """Closest approach (m, capped at R~) to the centre of cone j's obstacle if the vehicle
    changes from v_now to the candidate (vx, vy, vz) as the collision test models it
    (latency, then a ramp at max_accel) and flies it on: the relative position after the
    change, then the straight relative ray from there."""
    gx, gy, gz = vx - cs[j, VO0], vy - cs[j, VO0 + 1], vz - cs[j, VO0 + 2]
    dx, dy, dz = cs[j, D0], cs[j, D0 + 1], cs[j, D0 + 2]
    if mo.ramp:
        ex, ey, ez = vx - mo.v_now[0], vy - mo.v_now[1], vz - mo.v_now[2]
        tau = math.sqrt(ex * ex + ey * ey + ez * ez) / prm.max_accel
        k = prm.latency + 0.5 * tau
        h = 0.5 * tau
        dx -= cs[j, W0] * k + gx * h
        dy -= cs[j, W0 + 1] * k + gy * h
        dz -= cs[j, W0 + 2] * k + gz * h
    dd = dx * dx + dy * dy + dz * dz
    gd = gx * dx + gy * dy + gz * dz
    gg = gx * gx + gy * gy + gz * gz
    miss2 = dd - gd * gd / gg if (gd > 0.0) & (gg > TINY) else dd
    return min(math.sqrt(max(miss2, 0.0)), math.sqrt(cs[j, R2]))


@kernel
def least_bad_score(cs, prm, mo, v, worst, j) -> float:
    """Least-bad score of one candidate v (3,) with time to collision `worst` (s) when no
    candidate is safe; j is the most urgent cone. The closest approach to that obstacle
    first (MISS_WEIGHT s per m, up to R~: an obstacle faster than the vehicle is dodged
    sideways, not fled from), then the time to collision (time to replan), then the
    smallest closing speed on it (an unavoidable contact is the gentlest)."""
    closing = ((v[0] - cs[j, VO0]) * cs[j, U0] + (v[1] - cs[j, VO0 + 1]) * cs[j, U0 + 1]
               + (v[2] - cs[j, VO0 + 2]) * cs[j, U0 + 2])
    miss = urgent_miss(cs, prm, mo, j, v[0], v[1], v[2])
    return MISS_WEIGHT * miss + min(worst, SCORE_TTC_CAP) - CLOSING_WEIGHT * closing


@kernel
def exact_ttc(cs, prm, mo, v, i, order) -> float:
    """Exact time to collision (s) of candidate row i of v over all cones.

    The cones `order.first` are always tested; a cone of `order.rest` only while its lower
    bound on the reported time, L = (2/3)(|d| - R~) / max(|w|, |v| + |v_obs|), is below
    the minimum so far (no part of the ramp polygon reaches the cone earlier), so the
    answer is the full minimum."""
    first, rest, rest_gap, rest_vo, rest_wsp = (order.first, order.rest, order.rest_gap,
                                                order.rest_vo, order.rest_wsp)
    vx, vy, vz, vv, s4 = candidate_terms(prm, mo, v, i)
    m = np.inf
    for j in first:
        m = min(m, pair_test(cs, prm, mo, j, vx, vy, vz, vv, s4)[1])
    sp = math.sqrt(vv)
    for q in range(rest.shape[0]):
        if (2.0 / 3.0) * rest_gap[q] / max(rest_wsp[q], sp + rest_vo[q]) < m:
            m = min(m, pair_test(cs, prm, mo, rest[q], vx, vy, vz, vv, s4)[1])
    return m


@kernel
def least_bad(cs, prm, mo, pv, ub, order, j):
    """(velocity (3,), its ttc s) of the best least-bad score among blocked candidates
    pv (C, 3) with upper bounds ub (C,) s on their time to collision (free_of); j is the
    most urgent cone.

    Branch and bound: the candidate with the best score bound is made exact until the
    best score is an exact one (the same answer as scoring every candidate exactly)."""
    n = pv.shape[0]
    if n == 0:
        return np.zeros(3), 0.0
    worst = ub.copy()
    score = np.empty(n)
    exact = np.zeros(n, np.bool_)
    for i in range(n):
        score[i] = least_bad_score(cs, prm, mo, pv[i], worst[i], j)
    while True:
        i = int(np.argmax(score))
        if exact[i]:
            return pv[i].copy(), worst[i]
        worst[i] = exact_ttc(cs, prm, mo, pv, i, order)
        score[i] = least_bad_score(cs, prm, mo, pv[i], worst[i], j)
        exact[i] = True
