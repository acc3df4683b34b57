"""The VOSC planner (paper Algorithm 1): global B-spline tracking + VOSC velocity filter +
local B-spline replanning around threatening obstacles.

The route tracking it shares with the baseline (holds, leg speeds, the goal, the output
limits) is core.follower.RouteTracking.

Pure: time is an argument, no clocks, no I/O. ENU, m, s, m/s, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.bspline import LocalTrajectory, local_bspline
from vosc_mission.core.cones import Cones, cones_of, risk_quantile
from vosc_mission.core.escape import TrapMonitor, cluster_sphere
from vosc_mission.core.follower import RouteTracking
from vosc_mission.core.guidance import (
    Tracker,
    clip_norm,
    norm3,
    sensing_speed_limit,
)
from vosc_mission.core.route import (
    WaypointSpec,
)
from vosc_mission.core.route_kernel import past_blockage_k
from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits
from vosc_mission.core.vosc import (
    Avoidance,
    SearchBudget,
    decide,
    decide_params,
    tangent_basis,
)

# The tuning (replanning, avoidance, approach, tracking, escape) is data:
# PlannerParams' nested records (core.tuning, docs/tuning.md).


def _sq(a: np.ndarray) -> float:
    """Sum of the squares of all entries (non-finite if any entry is, or on overflow)."""
    a = a.ravel()
    return float(a.dot(a))


_MODES = {"free": "track", "speed": "avoid"}  # Avoidance.mode -> PlanDecision.mode


def _surprise_radii(obstacles: Obstacles, surprise: float) -> np.ndarray:
    """Radii (m) plus `surprise` s of each obstacle's speed: a moving obstacle may turn
    (bounce, manoeuvre), so the cones and the sensing-limited speed keep that room."""
    if surprise <= 0.0 or len(obstacles) == 0:
        return obstacles.radius
    return obstacles.radius + surprise * np.sqrt(np.einsum("ij,ij->i", obstacles.velocity,
                                                           obstacles.velocity))


class VoscPlanner(RouteTracking):
    """VOSC avoidance around a global cubic B-spline (Planner protocol, name "vosc").

    Every step: reference velocity from progress-based tracking of the active trajectory
    (the local replanning spline while one is active, else the global one); VOSC filter of
    that velocity against the sensed obstacles (`core.vosc.avoid`); on a threat, Algorithm 1
    replanning (at most every replan.period s while threats remain): guidance time T = the
    smallest time to collision, insertion point at k R~ from the obstacle centre predicted
    at the closest approach, local B-spline from the current state through it back onto the
    global trajectory. Output clamped to max_speed and max_accel * (t - t_prev).
    """

    name = "vosc"

    def __init__(self, route, limits: VehicleLimits, params: PlannerParams | None = None,
                 waypoints: tuple[WaypointSpec, ...] | None = None):
        super().__init__(route, limits, params, waypoints)
        self._z = risk_quantile(self.params.risk)
        lim, prm = self.limits, self.params
        # _past_blockage's look-ahead (step, points, lead): every 0.2 s over 2 ranges
        g = self._global
        dt = g.sample_step if g.sample_step > 0.0 else 1.0  # a single-waypoint route has no duration
        step = max(1, int(round(0.2 / dt)))
        self._look = (step, int(2.0 * lim.sensing_range / max(self.cruise, 1e-3) / dt) + 1,
                      max(1, int(round(g.lead / (step * dt)))))
        av = prm.avoid
        self._block_extra = lim.body_radius + prm.margin + av.buffer  # m, added to each radius
        self._kp = decide_params(  # the constants of the per-step decision (vosc.decide)
            surprise=av.surprise, extra=lim.body_radius + prm.margin, z=self._z,
            horizon=prm.horizon, sensing_range=lim.sensing_range, max_accel=lim.max_accel,
            latency=av.latency, min_safe_speed=av.min_safe_speed, cruise=self.cruise,
            sensing_limit=av.sensing_limit, max_speed=lim.max_speed, buffer=av.buffer,
            spare=av.spare, commit=av.commit, budget=SearchBudget(
                samples=av.search.samples, max_generators=av.search.max_generators,
                batch_budget=av.search.batch_budget, cascade=av.search.cascade),
            max_up=lim.max_climb, max_down=lim.max_descent, max_xy=lim.max_horizontal)
        self._local: Tracker | None = None
        self._rejoin_t = 0.0
        self._local_deadline = -math.inf
        self._next_replan = -math.inf
        self.replans = 0
        self._trap = TrapMonitor(stuck_radius=max(1.0, 0.5 * self.cruise),
                                 stuck_speed=0.25 * self.cruise, tuning=prm.escape)

    # -- static pockets -------------------------------------------------------------------

    def _enter_trap(self, t: float, p: np.ndarray, obstacles: Obstacles) -> bool:
        """Stuck: enclose the static cluster holding the vehicle in one virtual sphere."""
        g, lim = self._global, self.limits
        esc = self.params.escape
        static = np.einsum("ij,ij->i", obstacles.velocity, obstacles.velocity) < (
            esc.static_speed * esc.static_speed)
        if not static.any() or g.duration <= 0.0:
            self._trap.reset()
            return False
        pos = obstacles.position[static]
        r = np.maximum(obstacles.radius[static], 0.0) + lim.body_radius + self.params.margin
        i0 = int(g.progress / g.sample_step)
        ahead = 2.0 * lim.sensing_range / max(self.cruise, 1e-3)
        idx = np.arange(i0, min(i0 + int(ahead / g.sample_step) + 1, len(g.pos)),
                        max(1, int(round(0.2 / g.sample_step))))
        sphere = cluster_sphere(p, pos, r, g.pos[idx], esc.seed_gap, esc.touch_gap)
        if sphere is None:
            self._trap.reset()
            return False
        centre, radius = sphere
        buffer = self.params.avoid.buffer
        radius += buffer
        if float(np.linalg.norm(self.goal - centre)) <= radius:
            self._trap.reset()  # the goal is in the pocket: going around cannot help
            return False
        inside = np.linalg.norm(g.pos - centre, axis=1) < radius + buffer
        inside &= g.times >= g.progress
        hits = np.flatnonzero(inside)
        if len(hits):  # the first stretch inside: a route may come back through it later
            gaps = np.flatnonzero(np.diff(hits) > 1)
            hits = hits[: gaps[0] + 1] if len(gaps) else hits
        exit_s = float(g.times[hits[-1]]) + g.sample_step if len(hits) else math.inf
        self._trap.trap(t, p, (centre, radius), exit_s)
        return True

    def _with_virtual(self, obstacles: Obstacles) -> tuple[Obstacles, int]:
        """The sensed obstacles plus the active virtual spheres (static)."""
        virt = self._trap.active()
        if not virt:
            return obstacles, 0
        extra = self.limits.body_radius + self.params.margin
        pos = np.array([s.centre for s in virt])
        rad = np.array([s.radius - extra for s in virt])
        cov = obstacles.covariance
        if cov is not None:
            cov = np.concatenate([cov, np.zeros((len(virt), 3, 3))])
        return Obstacles(obstacles.ids + tuple(f"virtual-{i}" for i in range(len(virt))),
                         np.vstack([obstacles.position, pos]),
                         np.vstack([obstacles.velocity, np.zeros((len(virt), 3))]),
                         np.concatenate([obstacles.radius, rad]), cov), len(virt)

    # -- reference ------------------------------------------------------------------------

    def _reference(self, t: float, p: np.ndarray, v: np.ndarray,
                   obstacles: Obstacles) -> tuple[np.ndarray, bool, bool]:
        """(desired velocity, local trajectory active, skipped a blocked stretch).

        Global progress always advances. With less than approach.final_time s of the
        global trajectory left the reference is the direct final approach (`_final`).
        When the global trajectory near the vehicle runs through a sensed obstacle
        (R~ + avoid.buffer), the reference is the first trajectory
        point past the blocked stretch, flown at cruise speed: the VOSC filter then goes
        around the obstacle instead of stalling in front of it (reactive local minimum).
        A local trajectory is dropped when it is finished, left behind (drift), overdue
        (1.5 x its duration + 1 s) or when its point just ahead runs into an obstacle.
        """
        g = self._global
        fin = self._final(t, p, v)
        if fin is not None:
            self._local = None
            return fin, False, False
        if self._local is not None:
            v_ref, near = self._local.reference(p)
            drift = norm3(near - p)
            loc = self._local
            blocked = False
            if len(obstacles):
                ahead = np.array(loc.sample_at(loc.pos, loc.progress + loc.lead))
                r = obstacles.radius + self.limits.body_radius + self.params.margin
                e = obstacles.position - ahead
                blocked = bool((np.sqrt(np.add.reduce(e * e, axis=1)) < r).any())
            if (not loc.finished and drift <= self.params.replan.drift_limit and g.progress < self._rejoin_t
                    and t <= self._local_deadline and not blocked):
                return self._cap(v_ref), True, False
            self._local = None
        v_ref, _ = g.reference(p, t)
        target = self._past_blockage(obstacles)
        if target is not None:
            d = target - p
            n = norm3(d)
            if n > 1e-6:
                return self._cap(d * (self.cruise / n)), False, True
        return self._cap(v_ref), False, False

    def _past_blockage(self, obstacles: Obstacles) -> np.ndarray | None:
        """First global-trajectory point past a blocked stretch starting near the progress.

        Look-ahead points every 0.2 s over 2 sensing ranges of flight; a point is blocked
        when it lies within R~ + avoid.buffer of an obstacle centre (m). Only a stretch that
        starts within the tracking lead counts. The points are tested in order, each
        against the obstacles until one blocks it (compiled: route_kernel.past_blockage_k),
        up to the first clear one after the stretch: most steps test only the first few.
        """
        g = self._global
        if len(obstacles) == 0 or g.duration <= 0.0:
            return None
        step, ahead, lead = self._look
        i0 = int(g.progress / g.sample_step)
        stop = min(i0 + ahead, len(g.pos))
        n_pts = len(range(i0, stop, step))
        if n_pts < 2:
            return None
        k = past_blockage_k(g.pos, i0, stop, step,
                            np.ascontiguousarray(obstacles.position, float),
                            np.ascontiguousarray(obstacles.radius, float), self._block_extra,
                            min(n_pts - 1, lead))
        return None if k < 0 else g.pos[i0 + k * step]

    def safe_speed(self, obstacles: Obstacles, surprise: bool = False) -> float:
        """Sensing-limited speed (m/s): the desired velocity never exceeds it
        (avoid.sensing_limit).

        A real vehicle must be able to stop before an obstacle it first sees at the edge
        of its sensing range. Its size is unknown before it is seen: the largest inflated
        radius among the obstacles sensed now stands for it (R~ = radius + body_radius +
        margin, the avoid.surprise inflation of moving ones included; body_radius + margin
        when nothing is sensed). v_safe = sqrt((a L)^2 + 2 a d_free) - a L with
        d_free = sensing_range - R~, a = max_accel, L = avoid.latency (the reaction
        distance v L is part of the stop). Floored at min(avoid.min_safe_speed, cruise),
        capped at the
        cruise speed. Only the reference is capped: evasive VOSC velocities may be faster.
        """
        return self._safe_speed(_surprise_radii(obstacles, self.params.avoid.surprise)
                                if surprise else obstacles.radius)

    def _safe_speed(self, rad: np.ndarray) -> float:
        """safe_speed (m/s) for the (already inflated) obstacle radii `rad` (m)."""
        lim = self.limits
        r = lim.body_radius + self.params.margin
        if len(rad):
            top = float(rad.max())  # finite: every radius is (NaN propagates)
            if math.isfinite(top):
                r += max(top, 0.0)
            else:
                good = rad[np.isfinite(rad)]
                if len(good):
                    r += max(float(good.max()), 0.0)
        av = self.params.avoid
        v = sensing_speed_limit(lim.sensing_range, r, lim.max_accel, av.latency)
        return float(min(max(v, min(av.min_safe_speed, self.cruise)), self.cruise))

    # -- Algorithm 1 ----------------------------------------------------------------------

    def _cones_for(self, p: np.ndarray, v_ref: np.ndarray, obstacles: Obstacles,
                   cone_range: float) -> Cones:
        """The relative cones `plan` avoided (radii with the avoid.surprise inflation, for the
        capped reference velocity v_ref), again: only a replanning step needs them."""
        lim, prm = self.limits, self.params
        return cones_of(p, v_ref, obstacles.position, obstacles.velocity,
                        _surprise_radii(obstacles, prm.avoid.surprise), obstacles.covariance,
                        lim.body_radius,
                        prm.margin, self._z, cone_range, prm.horizon)

    def _replan(self, p: np.ndarray, v: np.ndarray, cones: Cones, av: Avoidance,
                detail: dict[str, float]) -> bool:
        """Algorithm 1, one round: a local B-spline around the most urgent threat.

        Guidance time T = smallest time to collision (Eq. 30); the obstacle is predicted at
        the time the vehicle passes it (Eq. 28): the closest approach under the VOSC
        velocity v*, refined to the time the local spline itself reaches the insertion
        point; the insertion point lies at k R~ from that centre (Eq. 29), pushed out by
        the obstacle's motion across in the time between the two estimates, on the side
        v* passes (replaced by the paper's side, opposite the obstacle's motion, when the
        obstacle crosses our way and that side is within 60 deg of the VOSC one: for an
        obstacle moving along our way it would send us backwards); one point, as in the
        paper (two more flanking it on the same circle gave unevener legs and fewer
        accepted trajectories, and went). The spline runs from the current position with
        v* through it to the first global-trajectory point past the obstacle that is clear
        of every sensed obstacle by k R~ and about a leg away; it is kept only if it is no detour of more than three times the
        direct time + 2 s and its samples stay outside R~ of every obstacle predicted at
        constant velocity. Otherwise the VOSC filter alone avoids (it also stays active
        while a local trajectory is flown).
        """
        thr = np.flatnonzero(cones.threat)
        v_star = av.velocity
        if len(thr) == 0 or float(np.linalg.norm(v_star)) < 0.2:
            return False
        i = int(thr[np.argmin(cones.ttc[thr])])
        detail["t_guidance"] = float(cones.ttc[i])
        detail["t_change"] = float(np.linalg.norm(v_star - v)) / self.limits.max_accel
        d, vo = cones.d[i], cones.v_obs[i]
        vr = v_star - vo
        vv = float(vr @ vr)
        if vv < 1e-12:
            return False
        t_ca = max(float(d @ vr) / vv, 0.0)  # closest approach under v*, s
        if t_ca < self.params.replan.min_insertion_time:
            return False
        rel = vr * t_ca - d  # vehicle relative to the obstacle centre at t_ca
        n_rel = float(np.linalg.norm(rel))
        if n_rel < 1e-6:
            rel, n_rel = tangent_basis(cones.u[i : i + 1], vr[None])[0][0], 1.0
        side = rel / n_rel
        so = float(np.linalg.norm(vo))
        crossing = abs(float(vo @ v_star)) <= 0.5 * so * float(np.linalg.norm(v_star))
        if so > 0.1 and crossing and float(-vo @ side) / so >= 0.5:
            side = -vo / so  # the paper's side, for crossing obstacles on the VOSC side
        obs_now = p + cones.d
        # Eq. 28 predicts the obstacle at the time the vehicle is abreast of it. The local
        # spline is uniform in time and passes the insertion point at half its duration,
        # which the closest approach under v* (t_ca) only estimates: a spline slower than
        # v* arrives later, when an obstacle moving our way is farther ahead, and its rejoin
        # leg then cuts in before the obstacle is passed. So the passing time is refined to
        # the spline's own, for at most replan.pass_rounds rounds, until within
        # replan.pass_tolerance. A round is kept only while the rounds contract (an obstacle
        # faster than the spline along its way, one overtaking us, has no such fixed point)
        # and only if its spline is accepted; the first round is the paper's.
        rp = self.params.replan
        plan, t_pass, rounds, t_try = None, t_ca, 0, t_ca
        residual = math.inf  # s, |passing time of the kept spline - the time it assumed|
        for _ in range(rp.pass_rounds):
            attempt = self._insertion(p, v_star, obs_now, cones, i, side, t_try,
                                      abs(t_try - t_ca))
            gap = -math.inf if attempt is None else self._local_gap(p, attempt, obs_now, cones)
            if rounds == 0 and attempt is not None:
                if gap == -math.inf:
                    detail["local_rejected"] = 1.0  # a detour longer than 3x the direct way
                else:
                    detail["local_min_gap"] = gap
            if not gap >= 0.0:
                break
            t_spline = 0.5 * attempt[0].duration  # the insertion point is the middle knot
            if abs(t_spline - t_try) >= residual:
                break  # not contracting: keep the previous round
            residual = abs(t_spline - t_try)
            plan, t_pass, rounds = attempt, t_try, rounds + 1
            detail["local_min_gap"] = gap
            if residual <= rp.pass_tolerance:
                break
            t_try = t_spline
        detail["t_closest"] = t_ca
        if plan is None:
            return False
        lt, q, t_join = plan
        detail.update({"insertion_x": float(q[0]), "insertion_y": float(q[1]),
                       "insertion_z": float(q[2]), "t_insertion": t_pass, "t_rejoin": t_join,
                       "local_duration": float(lt.duration), "pass_rounds": float(rounds)})
        trk = self.params.tracking
        self._local = Tracker(lt, max(self.cruise, float(np.linalg.norm(v_star))),
                              self.limits.max_accel, gain=trk.gain, lead=trk.lead,
                              window=trk.window, sample_dt=self.params.replan.sample_dt)
        self._rejoin_t = t_join
        self.replans += 1
        return True

    def _insertion(self, p: np.ndarray, v_star: np.ndarray, obs_now: np.ndarray,
                   cones: Cones, i: int, side: np.ndarray, t_pass: float, slack: float,
                   ) -> tuple[LocalTrajectory, np.ndarray, float] | None:
        """(local spline, insertion point, rejoin time on the global trajectory) around
        obstacle `i` passed `t_pass` s from now (Eqs. 28-29); None when there is nothing
        ahead to go around or no spline can be built.

        The insertion point lies at k R~ from the obstacle predicted at t_pass, pushed out
        by what the obstacle covers across the passing side in `slack` s (the spread of the
        passing-time estimates): k R~ kept for a pass that early or late.
        """
        vo, radius = cones.v_obs[i], float(cones.radius[i])
        k = self.params.expansion
        centre = obs_now[i] + vo * t_pass  # Eq. 28
        q = centre + (k * radius + abs(float(vo @ side)) * slack) * side  # Eq. 29
        g, gt = self.trajectory, self._global
        s0 = gt.progress
        # where the obstacle and the insertion point lie along the route: the first stretch
        # ahead within two sensing ranges (a route that comes back must not rejoin its
        # return leg)
        reach = 2.0 * self.limits.sensing_range + 2.0 * k * radius
        t_c = gt.follow(centre, s0, reach, rise=k * radius)
        t_q = gt.follow(q, s0, reach, rise=k * radius)
        if max(t_c, t_q) <= s0 + 1e-3:
            return None  # nothing ahead to go around: leave it to the velocity filter
        # Rejoin: the first global point (0.25 s grid) past the obstacle that is clear of all
        # sensed obstacles by k R~ and at least as far from the insertion point as it is
        # from the vehicle (the local spline is uniform in time: even legs, even speed).
        leg = float(np.linalg.norm(q - p))
        t0 = max(t_c, t_q)
        ts = np.minimum(t0 + 0.25 * np.arange(1, 81), g.duration)
        pts = gt.pos[np.minimum(np.rint(ts / gt.sample_step).astype(int), len(gt.pos) - 1)]
        ahead = (t_pass + ts - t0)[:, None, None]
        gap = (np.linalg.norm(pts[:, None, :] - (obs_now[None] + cones.v_obs[None] * ahead),
                              axis=2) - k * cones.radius[None])
        far = np.linalg.norm(pts - q, axis=1) >= leg
        ok = np.flatnonzero((gap > 0.0).all(axis=1) & far)
        t_join = float(ts[ok[0]] if len(ok) else ts[-1])
        p_j, v_j = gt.state(t_join)
        v0 = clip_norm(v_star, self.limits.max_speed)
        poly = float(np.linalg.norm(q - p) + np.linalg.norm(p_j - q))
        # the duration guess: the polyline at cruise speed (a spline is shorter than its
        # polyline, so it is flown at most at cruise on average); a longer guess (1.15 x)
        # passed the limits more often but slowed every detour by as much
        t_est = max(poly / max(self.cruise, 1e-3),
                    float(np.linalg.norm(v_j - v0)) / self.limits.max_accel, 0.1)
        try:  # the guess first (one limit check), the full search only if it fails
            lt = local_bspline(p, v0, q, p_j, v_j, self.cruise, self.limits.max_accel,
                               duration=t_est)
            if not lt.feasible:
                lt = local_bspline(p, v0, q, p_j, v_j, self.cruise, self.limits.max_accel)
        except ValueError:
            return None
        return lt, q, t_join

    def _local_gap(self, p: np.ndarray, plan: tuple[LocalTrajectory, np.ndarray, float],
                   obs_now: np.ndarray, cones: Cones) -> float:
        """Smallest gap (m) between the local spline of `plan` and every R~ sphere predicted
        at constant velocity (41 samples); -inf for a detour longer than three times the
        direct time + 2 s."""
        lt = plan[0]
        direct = float(np.linalg.norm(lt.goal - p)) / max(self.cruise, 1e-3)
        if lt.duration > 3.0 * direct + 2.0:
            return -math.inf
        ts = np.linspace(0.0, lt.duration, 41)
        path = np.asarray(lt.position(ts), float)
        obs_at = obs_now[None] + cones.v_obs[None] * ts[:, None, None]
        return float((np.linalg.norm(path[:, None, :] - obs_at, axis=2)
                      - cones.radius[None]).min())

    def plan(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> PlanDecision:
        p, v, early = self._pre(t, position, velocity)
        if early is not None:
            return early
        dropped = 0
        # a sum of squares of finite numbers is finite unless it overflows: a cheap test
        # (three BLAS dots) first, the exact one only when it fails
        if len(obstacles) and not math.isfinite(_sq(obstacles.position) + _sq(obstacles.velocity)
                                                + _sq(obstacles.radius)):
            good = (np.isfinite(obstacles.position).all(axis=1)
                    & np.isfinite(obstacles.velocity).all(axis=1)
                    & np.isfinite(obstacles.radius))
            if not good.all():  # a broken track must not poison the whole decision
                dropped = int((~good).sum())
                obstacles = obstacles.select(good)
        lim, prm = self.limits, self.params
        if self._done:  # hold the goal, but still get out of the way of what comes at us
            if len(obstacles) == 0:
                return self._done_decision(t, p, v)
            # the same decision as in flight (the same tuning: surprise, spare, commit)
            av, _, _ = decide(p, self._hold(p), v, obstacles, len(obstacles),
                              lim.sensing_range, self._kp)
            return self._done_decision(t, p, v, av.velocity)
        n_sensed = len(obstacles)
        trap = 0.0
        n_virtual = 0
        target = None
        escape = prm.escape.enabled
        if escape:
            g = self._global
            stuck = self._trap.update(t, p, g.progress, norm3(v))
            if (stuck and len(obstacles) and g.progress < g.duration - prm.approach.final_time
                    and self._hold_since is None):  # hovering at a hold is not stuck
                trap = 2.0 if self._enter_trap(t, p, obstacles) else 0.0
            target = self._trap.backoff_target(t, p)
        if target is not None:  # back out of a pocket along the way we came
            self._local = None
            d = target - p
            v_ref = d * (prm.escape.backoff_speed * self.cruise / max(norm3(d), 1e-9))
            local = skipped = False
            trap = max(trap, 1.0)
        else:
            if escape:
                obstacles, n_virtual = self._with_virtual(obstacles)
            v_ref, local, skipped = self._reference(t, p, v, obstacles)
        # obstacles are already limited to the sensing range; virtual spheres may lie beyond.
        # One compiled call: surprise radii, v_ref capped at safe_speed(sensed, surprise=True)
        # (avoid.sensing_limit), the cones for it and the VOSC search (self._cones_for: the same)
        cone_range = math.inf if n_virtual else lim.sensing_range
        av, v_ref, v_safe = decide(p, v_ref, v, obstacles, n_sensed, cone_range, self._kp)
        detail: dict[str, float] = {
            "progress": self._global.progress,
            "local": float(local),
            "skip": float(skipped),
            "deflection_deg": math.degrees(av.deflection),
            "candidates": float(av.candidates),
            "obstacles": float(len(obstacles)),
            "v_safe": v_safe,
            "trap": trap,
            "virtual": float(n_virtual),
        }
        if dropped:
            detail["dropped"] = float(dropped)
        if math.isfinite(av.min_ttc):
            detail["min_ttc"] = av.min_ttc
        replanned = False
        if av.mode in ("avoid", "speed", "brake") and t >= self._next_replan:
            cones = self._cones_for(p, v_ref, obstacles, cone_range)
            replanned = self._replan(p, v, cones, av, detail)
            # attempts are throttled too (a replan costs ~1-2 ms); a failed one waits longer
            self._next_replan = t + (prm.replan.period if replanned else prm.replan.backoff)
            if replanned and self._local is not None:
                self._local_deadline = t + 1.5 * self._local.duration + 1.0
        cmd = self._limit(t, av.velocity, v)
        mode = _MODES.get(av.mode, av.mode)
        if trap and mode == "track":
            mode = "avoid"  # backing out of a pocket
        return PlanDecision(cmd, mode=mode, threats=av.threats, replanned=replanned,
                            detail=detail)
