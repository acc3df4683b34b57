"""The compiled VOSC decision (`core.vosc.avoid`, `core.vosc.decide`), numba: the top of
the kernels, read top-down.

One call of `avoid_kernel` is one whole decision (paper Sec. III-A, with the safety
additions of core.vosc.avoid): escape from inside an inflated radius, push-out near one,
the free test, then the search among the relevant cones (`search`: the candidate classes
of candidates_kernel tried in order of preference, each against the exact collision test
of collision_kernel, the least-bad choice when none is safe). `decide_kernel` is one
planner step from the tracks: the sensing-limited speed, the cones (cones_kernel) and the
decision. The parameters travel as one record (vosc_params_kernel.SearchParams), the
vehicle's velocity as another (Motion), the relevant cones as one packed table (cs).
Scalar loops over (candidate, cone) pairs, compiled once per machine (cached on disk):
a decision costs microseconds instead of hundreds of ~1 us numpy calls. Velocity space
ENU, m/s; distances m; times s; angles rad.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.candidates_kernel import (
    boundary,
    cap_candidates,
    cap_intersections_k,
    cheapest_free,
    dodges,
    nearest_rows,
    refine,
    sample_grid,
)
from vosc_mission.core.collision_kernel import (
    cone_order,
    exact_ttc,
    free_of,
    hit_matrix,
    into_box,
    least_bad,
    scan,
)
from vosc_mission.core.cones_kernel import (
    pack_cones,
    relative_cones_k,
    set_desired,
    tangent_basis_k,
)
from vosc_mission.core.kernel_jit import kernel, stage
from vosc_mission.core.vosc_params_kernel import (
    AVOID,
    BATCH_BUDGET,
    BRAKE,
    CAP_GENERATORS,
    CASCADE,
    CERTAIN_SHARES,
    DW,
    ESCAPE,
    ESCAPE_PAD,
    FASTER,
    FREE,
    MAX_GENERATORS,
    MIN_BATCH,
    NEAREST_BLOCKED,
    OTHER_SPEEDS,
    PUSH_MIN_SHARE,
    SAMPLES,
    SLOW,
    SPEED,
    STILL_SPEEDS,
    SWEEP_SHARES,
    TINY,
    TTC,
    TTCW,
    Motion,
    SearchParams,
    angle3,
    column,
    dot3,
    norm3,
    search_params,
    stable_order,
)

__all__ = ["AVOID", "BATCH_BUDGET", "BRAKE", "CASCADE", "ESCAPE", "FREE", "MAX_GENERATORS",
           "SAMPLES", "SPEED", "Motion", "SearchParams", "avoid_kernel",
           "cap_intersections_k", "decide_kernel", "relative_cones_k", "search_params",
           "tangent_basis_k"]

MIN_GENERATORS, MIN_SAMPLES = 2, 6  # the budget never cuts below these
BUDGET_SAMPLES = 12  # samples per generator the budget counts when it caps generators


# -- before the search: escape, push-out, the free test -------------------------------------


@kernel
def escape_velocity(u, radius, dist, inside, max_speed):
    """Inside an inflated radius: escape at max_speed along the summed contact normals
    weighted by penetration (m/s)."""
    s = np.zeros(3)
    for j in range(u.shape[0]):
        if inside[j]:
            s += ((radius[j] - dist[j]) + ESCAPE_PAD) * u[j]
    n = -s
    nn = norm3(n)
    if nn <= 1e-9:  # symmetric pinch: deterministic tie-break, climb
        n[:] = 0.0
        n[2] = 1.0
        nn = 1.0
    return n * (max_speed / nn)


@kernel
def weighted_sum(w, u):
    """sum_q w[q] u[q] (3,)."""
    out = np.zeros(3)
    for q in range(u.shape[0]):
        out += w[q] * u[q]
    return out


@kernel
def push_out(v_des, u_all, vo_all, radius_all, dist_all, near, buffer, gain, max_speed):
    """Obstacles closer than R~ + buffer (m): v_des slid onto their tangent planes (the
    approaching part removed, the speed kept) plus an outward push of gain (1/s) times
    the intrusion (m/s)."""
    sel = np.flatnonzero(near)
    u = u_all[sel]
    vo = vo_all[sel]
    speed = norm3(v_des)
    closing = np.empty(sel.shape[0])
    for q in range(sel.shape[0]):
        closing[q] = dot3(v_des - vo[q], u[q])
    v = v_des - weighted_sum(np.maximum(closing, 0.0), u)
    if speed > SLOW and (closing > 0.0).any():
        n = norm3(v)
        if n < PUSH_MIN_SHARE * speed:
            q0 = np.flatnonzero(closing > 0.0)[0]
            w1, _ = tangent_basis_k(u[q0:q0 + 1], (v_des - vo[q0]).reshape(1, 3))
            v = v + PUSH_MIN_SHARE * speed * w1[0]
            n = norm3(v)
        v = v * (speed / max(n, 1e-9))
        back = np.empty(sel.shape[0])
        for q in range(sel.shape[0]):
            back[q] = dot3(v - vo[q], u[q])
        v = v - weighted_sum(np.maximum(back, 0.0), u)
    push = np.empty(sel.shape[0])
    for q in range(sel.shape[0]):
        push[q] = gain * (radius_all[sel[q]] + buffer - dist_all[sel[q]])
    v = v - weighted_sum(np.maximum(push, 0.0), u)
    n = norm3(v)
    return v * (max_speed / n) if n > max_speed else v


@kernel
def clearly_free(v_des, d, dist, radius, v_obs, v_now, ramp, max_accel, latency) -> bool:
    """Cheap sufficient test that v_des passes every collision test: its closest approach
    to every centre stays beyond R~ (plus, with the velocity-change model, how far the
    vehicle gets at v_now - v_obs before it flies v_des)."""
    k = 0.0
    if ramp:
        dvx, dvy, dvz = v_des[0] - v_now[0], v_des[1] - v_now[1], v_des[2] - v_now[2]
        k = latency + 0.5 * math.sqrt(dvx * dvx + dvy * dvy + dvz * dvz) / max_accel
    for j in range(d.shape[0]):
        vr = v_des - v_obs[j]
        b = dot3(vr, d[j])
        a = dot3(vr, vr)
        dd = dist[j] * dist[j]
        d_ca2 = dd - b * b / max(a, TINY) if b > 0.0 else dd
        reach = radius[j]
        if ramp:
            w = v_now - v_obs[j]
            reach = radius[j] + k * norm3(w)
        if not d_ca2 > reach * reach:
            return False
    return True


# -- the search --------------------------------------------------------------------------


@stage
def reachable_cones(d, dist, radius, v_obs, in_range, prm):
    """Rows of the relevant cones: in sensing range and reachable within the horizon at
    max_speed (|d| - R~ <= horizon x (max_speed + |v_obs|))."""
    n_all = d.shape[0]
    keep = np.zeros(n_all, np.bool_)
    for j in range(n_all):
        vo = math.sqrt(dot3(v_obs[j], v_obs[j]))
        keep[j] = in_range[j] and (dist[j] - radius[j]) <= prm.horizon * (prm.max_speed + vo)
    return np.flatnonzero(keep)


@stage
def batch_budget(prm, n_t):
    """(candidates per batch, generators, samples per generator) for n_t cones: the
    candidates x cones of one batch stay near prm.batch_budget, so hundreds of cones get
    fewer samples and generators (at least MIN_GENERATORS and MIN_SAMPLES)."""
    per_batch = max(MIN_BATCH, prm.batch_budget // max(n_t, 1))
    max_generators = int(min(prm.max_generators, max(MIN_GENERATORS, per_batch // BUDGET_SAMPLES)))
    samples = int(min(prm.samples, max(MIN_SAMPLES, per_batch // (2 * max_generators))))
    return per_batch, max_generators, samples


@stage
def contact_certain(cs, threats, latency) -> bool:
    """A threat is met during the reaction latency at the current velocity (s)."""
    for t in threats:
        if cs[t, TTCW] < latency:
            return True
    return False


@stage
def certain_contact_choice(cs, prm, mo, order, v_des, s_des, gen, n_thr):
    """Contact within the latency is certain: only the least bad of stop, the dodges from
    the most urgent cone and slower v_des (CERTAIN_SHARES). The decision tuple."""
    few = 9 + (2 if s_des > SLOW else 0)
    cand = np.zeros((few, 3))
    cand[1:9] = dodges(cs, gen[0], prm.max_speed)
    if s_des > SLOW:
        cand[9] = CERTAIN_SHARES[0] * v_des
        cand[10] = CERTAIN_SHARES[1] * v_des
    free, ub0 = free_of(cs, prm, mo, cand, order.all)
    best = cheapest_free(cand, free, v_des, s_des, prm, mo)
    if best >= 0:
        v = cand[best].copy()
        mode = BRAKE if not (v != 0.0).any() else AVOID
        t = exact_ttc(cs, prm, mo, cand, best, order)
        return v, mode, n_thr, angle3(v_des, v), True, t, few
    v, t = least_bad(cs, prm, mo, cand, ub0, order, gen[0])
    return v, BRAKE, n_thr, angle3(v_des, v), False, t, few


@stage
def near_generatrix_point(cs, prm, mo, order, v_des, s_des, threats):
    """One threat: the paper's point B, where the near generatrix meets the speed sphere
    (same speed, least deflection; Eqs. 11-17), on the cone re-seen after the velocity
    change. While the vehicle moves away from the obstacle at its current velocity (d.w <
    0: skimming past it) B is also taken on the cone as seen now (k = 0), the cheaper free
    one wins: the re-seen cone is then the narrower one, its B lies inside the real cone
    and is blocked by the change itself, and the search turned the vehicle far round or
    braked. While it closes in the re-seen cone is the wider, safer one and stays the only
    one (the cone as seen now there relies on the change model alone: on PX4 SITL, whose
    velocity loop lags more than the model, it let an overtaking obstacle through).
    Returns (found, velocity (3,), ttc s, candidates evaluated, the candidates (0-2, 3),
    their time bounds)."""
    as_now = mo.ramp and cs[threats[0], DW] < 0.0
    n_b = 2 if as_now else 1
    kb = np.full(n_b, np.nan)
    if as_now:
        kb[1] = 0.0
    pb, okb = boundary(cs, prm, mo, np.full(n_b, threats[0]), np.ones(n_b), np.zeros(n_b),
                       np.zeros(n_b, np.int64), np.full(n_b, s_des), kb)
    keep = np.flatnonzero(okb)
    if not keep.shape[0]:
        return False, np.zeros(3), 0.0, 0, np.zeros((0, 3)), np.zeros(0)
    pb = np.ascontiguousarray(pb[keep])
    fb, ub_b = free_of(cs, prm, mo, pb, order.all)
    best = cheapest_free(pb, fb, v_des, s_des, prm, mo)
    if best >= 0:
        t = exact_ttc(cs, prm, mo, pb, best, order)
        return True, pb[best].copy(), t, pb.shape[0], pb, ub_b
    return False, np.zeros(3), 0.0, pb.shape[0], pb, ub_b


@stage
def same_speed_boundary(cs, prm, mo, order, v_des, s_des, gen, samples, step):
    """Same speed: `samples` generatrices of every generator's exact boundary (Eqs.
    12-16) and the cap-circle intersections K of overlapping caps (Eqs. 23-27); the
    cheapest free one, a boundary sample refined. Returns (found, velocity, ttc s,
    candidates evaluated, the candidates, their time bounds, and the sample grid: cone,
    phi, cos phi, sin phi, root)."""
    g1, p1, cp1, sp1, r1 = sample_grid(cs, gen, samples, s_des)
    n1 = g1.shape[0]
    v1, ok1 = boundary(cs, prm, mo, g1, cp1, sp1, r1, np.full(n1, s_des), np.full(n1, np.nan))
    keep1 = np.flatnonzero(ok1)
    vk = cap_candidates(cs, gen, s_des)
    cand = np.concatenate((v1[keep1], vk))
    n_eval = cand.shape[0]
    free, ub = free_of(cs, prm, mo, cand, order.all)
    best = cheapest_free(cand, free, v_des, s_des, prm, mo)
    found, v, t = False, np.zeros(3), 0.0
    if best >= keep1.shape[0]:  # a cap intersection K
        found, v = True, cand[best].copy()
        t = exact_ttc(cs, prm, mo, cand, best, order)
    elif best >= 0:
        r = keep1[best]
        v, t, n_add = refine(cs, prm, mo, order, cand, best, g1[r], p1[r], r1[r],
                             np.full(1, np.nan), step, s_des, v_des)
        found, n_eval = True, n_eval + n_add
    return found, v, t, n_eval, cand, ub, g1, p1, cp1, sp1, r1


@stage
def velocity_change_sweep(cs, prm, mo, order, v_des, s_des, step, g1, p1, cp1, sp1, r1):
    """The same generatrices with the cone re-seen after a sweep of the velocity-change
    time k = latency + tau_max / 2 x SWEEP_SHARES (tau_max = (|v_des| + |v_now|) /
    max_accel). Returns (found, velocity, ttc s, candidates evaluated, the candidates,
    their time bounds)."""
    n1 = g1.shape[0]
    tau_max = (s_des + mo.s_now) / prm.max_accel
    i2 = np.concatenate((g1, g1))
    p2 = np.concatenate((p1, p1))
    r2 = np.concatenate((r1, r1))
    k2 = np.empty(2 * n1)
    k2[:n1] = prm.latency + 0.5 * tau_max * SWEEP_SHARES[0]
    k2[n1:] = prm.latency + 0.5 * tau_max * SWEEP_SHARES[1]
    v2, ok2 = boundary(cs, prm, mo, i2, np.concatenate((cp1, cp1)), np.concatenate((sp1, sp1)),
                       r2, np.full(2 * n1, s_des), k2)
    keep2 = np.flatnonzero(ok2)
    cand = np.ascontiguousarray(v2[keep2])
    n_eval = cand.shape[0]
    free, ub = free_of(cs, prm, mo, cand, order.all)
    best = cheapest_free(cand, free, v_des, s_des, prm, mo)
    if best >= 0:
        r = keep2[best]
        v, t, n_add = refine(cs, prm, mo, order, cand, best, i2[r], p2[r], r2[r], k2[r:r + 1],
                             step, s_des, v_des)
        return True, v, t, n_eval + n_add, cand, ub
    return False, np.zeros(3), 0.0, n_eval, cand, ub


@stage
def blocker_boundary(cs, prm, mo, order, v_des, s_des, gen, max_generators, samples, step,
                     same, sweep):
    """Same speed once more, with the cones that block the NEAREST_BLOCKED candidates of
    each earlier class (`same`, `sweep`) nearest v_des: their sampled boundaries and, with
    few generators, the cap intersections with them. Returns (found, velocity, ttc s,
    candidates evaluated, the candidates, their time bounds)."""
    n_t = cs.shape[0]
    near_rows = np.concatenate((nearest_rows(same, v_des, NEAREST_BLOCKED),
                                same.shape[0] + nearest_rows(sweep, v_des, NEAREST_BLOCKED)))
    near_v = np.concatenate((same, sweep))[near_rows]
    new = np.zeros(0, np.int64)
    if near_rows.shape[0]:
        hm = hit_matrix(cs, prm, mo, np.ascontiguousarray(near_v))
        blockers = np.zeros(n_t, np.bool_)
        for q in range(hm.shape[0]):
            blockers |= hm[q]
        blockers[gen] = False
        new = np.flatnonzero(blockers)
    if not new.shape[0]:
        return False, np.zeros(3), 0.0, 0, np.zeros((0, 3)), np.zeros(0)
    urgent = new[stable_order(column(cs, new, TTC))][:max_generators - gen.shape[0]]
    g5, p5, cp5, sp5, r5 = sample_grid(cs, urgent, samples, s_des)
    v5, ok5 = boundary(cs, prm, mo, g5, cp5, sp5, r5, np.full(g5.shape[0], s_des),
                       np.full(g5.shape[0], np.nan))
    keep5 = np.flatnonzero(ok5)
    if gen.shape[0] < CAP_GENERATORS:
        vk5 = cap_candidates(cs, np.concatenate((gen, urgent)), s_des)
    else:
        vk5 = np.zeros((0, 3))
    cand = np.concatenate((v5[keep5], vk5))
    n_eval = cand.shape[0]
    free, ub = free_of(cs, prm, mo, cand, order.all)
    best = cheapest_free(cand, free, v_des, s_des, prm, mo)
    if best >= keep5.shape[0]:
        v = cand[best].copy()
        t = exact_ttc(cs, prm, mo, cand, best, order)
        return True, v, t, n_eval, cand, ub
    if best >= 0:
        r = keep5[best]
        v, t, n_add = refine(cs, prm, mo, order, cand, best, g5[r], p5[r], r5[r],
                             np.full(1, np.nan), step, s_des, v_des)
        return True, v, t, n_eval + n_add, cand, ub
    return False, np.zeros(3), 0.0, n_eval, cand, ub


@stage
def other_speeds(cs, prm, mo, order, v_des, s_des, gen, per_batch):
    """Other speeds (OTHER_SPEEDS and FASTER shares; STILL_SPEEDS of max_speed when v_des is
    zero) on the boundaries of the most urgent generators, standing still, the dodges and
    v_des scaled to each speed; the cheapest free one (closest to v_des). Returns (found,
    velocity, mode, ttc s, candidates evaluated, the candidates, their time bounds)."""
    max_speed = prm.max_speed
    has_speed = s_des > SLOW
    if has_speed:
        sp_list = np.array([OTHER_SPEEDS[0] * s_des, OTHER_SPEEDS[1] * s_des,
                            OTHER_SPEEDS[2] * s_des,
                            s_des + (max_speed - s_des) * FASTER[0],
                            s_des + (max_speed - s_des) * FASTER[1]])
    else:
        sp_list = max_speed * np.array([STILL_SPEEDS[0], STILL_SPEEDS[1], STILL_SPEEDS[2],
                                        STILL_SPEEDS[3]])
    sp_ok = np.zeros(sp_list.shape[0], np.bool_)
    for q in range(sp_list.shape[0]):
        x = sp_list[q]
        sp_ok[q] = x > 1e-3 and x <= max_speed + 1e-12 and abs(x - s_des) > SLOW
    speeds = np.unique(sp_list[sp_ok])
    n_sp = speeds.shape[0]
    speed_top = max(speeds.max(), s_des) if n_sp else s_des
    n_g = int(min(4, gen.shape[0], max(1, per_batch // (n_sp * 8 + 1))))
    n_s = int(max(4, min(8, per_batch // max(1, n_sp * n_g))))
    g4, _, cp4, sp4, r4 = sample_grid(cs, gen[:n_g], n_s, speed_top)
    n4 = g4.shape[0] * n_sp
    idx = np.empty(n4, np.int64)
    cphi, sphi = np.empty(n4), np.empty(n4)
    root = np.empty(n4, np.int64)
    speed = np.empty(n4)
    r = 0
    for a in range(g4.shape[0]):
        for q in range(n_sp):
            idx[r], cphi[r], sphi[r], root[r], speed[r] = g4[a], cp4[a], sp4[a], r4[a], speeds[q]
            r += 1
    v4, ok4 = boundary(cs, prm, mo, idx, cphi, sphi, root, speed, np.full(n4, np.nan))
    keep4 = np.flatnonzero(ok4)
    n_extra = 9 + (n_sp if has_speed else 0)
    cand = np.zeros((keep4.shape[0] + n_extra, 3))
    cand[:keep4.shape[0]] = v4[keep4]
    lo = keep4.shape[0]  # then standing still (zeros), the dodges, v_des scaled
    cand[lo + 1:lo + 9] = dodges(cs, gen[0], max_speed)
    if has_speed:
        for q in range(n_sp):
            cand[lo + 9 + q] = (speeds[q] / s_des) * v_des
    n_eval = cand.shape[0]
    free, ub = free_of(cs, prm, mo, cand, order.all)
    best = cheapest_free(cand, free, v_des, s_des, prm, mo)
    if best >= 0:
        v = cand[best].copy()
        mode = BRAKE if norm3(v) == 0.0 else SPEED
        t = exact_ttc(cs, prm, mo, cand, best, order)
        return True, v, mode, t, n_eval, cand, ub
    return False, np.zeros(3), BRAKE, 0.0, n_eval, cand, ub


@stage
def search(cs, prm, mo, v_des, s_des, threats):
    """The VOSC search among the relevant cones cs once v_des is blocked by `threats`;
    classes in order of preference, each generated only when the ones before hold nothing
    safe: a certain contact (the least bad of a few), the near generatrix point B (one
    threat), the same-speed boundaries with the cap intersections K, the velocity-change
    sweep, the cones blocking the nearest candidates, other speeds; when nothing is safe
    the least bad candidate seen (largest miss distance and time to collision, then the
    gentlest contact).
    Returns (velocity (3,), mode, threats, deflection rad, feasible, min_ttc s,
    candidates evaluated)."""
    n_thr = threats.shape[0]
    set_desired(cs, v_des)
    per_batch, max_generators, samples = batch_budget(prm, cs.shape[0])
    gen = threats[stable_order(column(cs, threats, TTC))][:max_generators]
    order = cone_order(cs, prm, mo)
    if mo.ramp and contact_certain(cs, threats, prm.latency):
        return certain_contact_choice(cs, prm, mo, order, v_des, s_des, gen, n_thr)
    n_eval = 0
    vb = np.zeros((0, 3))
    ub_b = np.zeros(0)
    if s_des > SLOW and n_thr == 1:
        found, v, t, n_add, vb, ub_b = near_generatrix_point(cs, prm, mo, order, v_des, s_des,
                                                             threats)
        n_eval += n_add
        if found:
            return v, AVOID, n_thr, angle3(v_des, v), True, t, n_eval
    has_speed = s_des > SLOW
    step = 2.0 * math.pi / samples
    same = sweep = np.zeros((0, 3))
    ub_same = ub_sweep = np.zeros(0)
    if has_speed:
        found, v, t, n_add, same, ub_same, g1, p1, cp1, sp1, r1 = same_speed_boundary(
            cs, prm, mo, order, v_des, s_des, gen, samples, step)
        n_eval += n_add
        if found:
            return v, AVOID, n_thr, angle3(v_des, v), True, t, n_eval
        if mo.ramp:
            found, v, t, n_add, sweep, ub_sweep = velocity_change_sweep(
                cs, prm, mo, order, v_des, s_des, step, g1, p1, cp1, sp1, r1)
            n_eval += n_add
            if found:
                return v, AVOID, n_thr, angle3(v_des, v), True, t, n_eval
    blocked = np.zeros((0, 3))
    ub_blocked = np.zeros(0)
    if has_speed and gen.shape[0] < max_generators:
        found, v, t, n_add, blocked, ub_blocked = blocker_boundary(
            cs, prm, mo, order, v_des, s_des, gen, max_generators, samples, step, same, sweep)
        n_eval += n_add
        if found:
            return v, AVOID, n_thr, angle3(v_des, v), True, t, n_eval
    found, v, mode, t, n_add, others, ub_others = other_speeds(cs, prm, mo, order, v_des,
                                                               s_des, gen, per_batch)
    n_eval += n_add
    if found:
        return v, mode, n_thr, angle3(v_des, v), True, t, n_eval
    pool = np.concatenate((vb, same, sweep, others, blocked))
    ub = np.concatenate((ub_b, ub_same, ub_sweep, ub_others, ub_blocked))
    v, t = least_bad(cs, prm, mo, pool, ub, order, gen[0])
    return v, BRAKE, n_thr, angle3(v_des, v), False, t, n_eval


@kernel
def avoid_kernel(v_des, d, dist, u, radius, v_obs, ttc, inside_all, in_range, prm, mo):
    """One VOSC decision for the cone fields (relative_cones_k) with the parameters prm
    (SearchParams) from the motion mo (Motion); v_des (3,) m/s is finite and within
    max_speed. Inside an inflated radius: escape; near one: push out; v_des clearly free
    or blocked by no relevant cone: v_des; else the search. Returns (velocity (3,), mode,
    threats, deflection rad, feasible, min_ttc s, candidates evaluated). Every velocity
    is taken as the autopilot flies it: scaled into its box (prm.max_up, max_down, max_xy)."""
    v_des = into_box(prm, v_des)
    s_des = norm3(v_des)
    inside = inside_all & in_range
    if inside.any():
        v = into_box(prm, escape_velocity(u, radius, dist, inside, prm.max_speed))
        return v, ESCAPE, int(inside.sum()), angle3(v_des, v), False, 0.0, 0
    near = in_range & (dist < radius + prm.buffer)
    if near.any():
        v_des = into_box(prm, push_out(v_des, u, v_obs, radius, dist, near, prm.buffer,
                                       prm.push_gain, prm.max_speed))
        s_des = norm3(v_des)
    # free test (cheap, sufficient) over every cone, as the reference does
    if d.shape[0] == 0 or clearly_free(v_des, d, dist, radius, v_obs, mo.v_now, mo.ramp,
                                       prm.max_accel, prm.latency):
        return v_des, FREE, 0, 0.0, True, np.inf, 0
    sel = reachable_cones(d, dist, radius, v_obs, in_range, prm)
    if sel.shape[0] == 0:
        return v_des, FREE, 0, 0.0, True, np.inf, 0
    cs = pack_cones(sel, d, dist, u, radius, v_obs, ttc, prm, mo)
    hits, ttc_des = scan(cs, prm, mo, v_des)
    threats = np.flatnonzero(hits)
    if threats.shape[0] == 0:
        return v_des, FREE, 0, 0.0, True, ttc_des, 0
    v, mode, n_thr, deflection, feasible, min_ttc, n_cand = search(cs, prm, mo, v_des, s_des,
                                                                   threats)
    return into_box(prm, v), mode, n_thr, deflection, feasible, min_ttc, n_cand


# -- one planner step ------------------------------------------------------------------------


@kernel
def clip_norm(v, limit):
    """v (3,) scaled down to norm <= limit; zeros when not finite (core.guidance.clip_norm)."""
    n = norm3(v)
    if not math.isfinite(n):
        return np.zeros(3)
    return v * (limit / n) if n > limit else v.copy()


@kernel
def decide_kernel(p, v_ref, v_now, pos, vel, rad, cov, has_cov, n_sensed, cone_range, prm):
    """One planner decision from the tracks (VoscPlanner.plan): inflate the radii by
    the `surprise` share of each obstacle's speed, cap the reference velocity v_ref (3,)
    m/s at the sensing-limited speed of the first n_sensed obstacles (the rest are
    virtual spheres), build the relative cones for that velocity (obstacles beyond
    cone_range m are never threats) and run the VOSC decision (avoid_kernel) from the
    current velocity v_now, with the parameters prm (SearchParams, core.vosc.decide_params).

    Returns (capped v_ref, sensing-limited speed m/s, velocity (3,), mode, threats,
    deflection rad, feasible, min_ttc s, candidates evaluated)."""
    n = pos.shape[0]
    surprise = prm.surprise
    rad_s = rad.copy()
    if surprise > 0.0:
        for i in range(n):  # |v_obs| summed as np.einsum sums a 3-row
            rad_s[i] = rad[i] + surprise * math.sqrt(
                (vel[i, 0] * vel[i, 0] + vel[i, 2] * vel[i, 2]) + vel[i, 1] * vel[i, 1])
    # sensing-limited speed (core.guidance.sensing_speed_limit of the largest radius)
    r = prm.extra
    top = -np.inf
    for i in range(min(n_sensed, n)):
        if math.isfinite(rad_s[i]):
            top = max(top, rad_s[i])
    if top > -np.inf:
        r += max(top, 0.0)
    amax, lat, cruise = prm.max_accel, prm.latency, prm.cruise
    d_free = prm.sensing_range - r
    v_safe = 0.0
    if d_free > 0.0 and amax > 0.0:
        al = amax * max(lat, 0.0)
        v_safe = math.sqrt(al * al + 2.0 * amax * d_free) - al
    v_safe = min(max(v_safe, prm.floor), cruise)
    v_ref = clip_norm(v_ref, v_safe) if prm.cap else v_ref.copy()
    d, dist, u, radius, _v_rel, _alpha, _beta, ttc, inside, in_range, _app, _thr = (
        relative_cones_k(p, v_ref, pos, vel, rad_s, cov, has_cov, prm.extra, prm.z,
                         cone_range, prm.horizon, False))
    # core.vosc.avoid's input handling: v_des finite and within max_speed
    max_speed = prm.max_speed
    v_des = v_ref.copy()
    s_des = norm3(v_des)
    if not math.isfinite(s_des):
        v_des, s_des = np.zeros(3), 0.0
    if s_des > max_speed:
        v_des = v_des * (max_speed / s_des)
    mo = Motion(math.isfinite(amax) and amax > 0.0, v_now, norm3(v_now))
    v, mode, threats, deflection, feasible, min_ttc, n_cand = avoid_kernel(
        v_des, d, dist, u, radius, vel, ttc, inside, in_range, prm, mo)
    return v_ref, v_safe, v, mode, threats, deflection, feasible, min_ttc, n_cand
