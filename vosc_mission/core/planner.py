"""The VOSC planner (paper Algorithm 1): global B-spline tracking + VOSC velocity filter +
local B-spline replanning around threatening obstacles.

Pure: time is an argument, no clocks, no I/O. ENU, m, s, m/s, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.bspline import GlobalTrajectory, local_bspline
from vosc_mission.core.cones import Cones, relative_cones, risk_quantile
from vosc_mission.core.guidance import RateLimiter, Tracker, clip_norm
from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits
from vosc_mission.core.vosc import Avoidance, avoid, tangent_basis

REPLAN_PERIOD = 0.25  # s, Algorithm 1 loops at most this often while threats remain
MIN_INSERTION_TIME = 0.3  # s, closer insertion points are left to the velocity filter
LATENCY = 0.1  # s, assumed delay before a new velocity command takes effect
BUFFER = 0.3  # m, kept between the vehicle and every inflated radius R~
DRIFT_LIMIT = 5.0  # m, a local trajectory farther than this from the vehicle is dropped


def _check_route(route) -> np.ndarray:
    r = np.asarray(route, float)
    if r.ndim != 2 or r.shape[1] != 3 or len(r) < 1:
        raise ValueError(f"route: expected (M, 3) waypoints, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("route: waypoints must be finite")
    return r


def _cruise(limits: VehicleLimits, params: PlannerParams) -> float:
    c = limits.max_speed if params.cruise_speed is None else params.cruise_speed
    return float(min(c, limits.max_speed))


class _Base:
    """Route tracking and output limiting shared by VoscPlanner and BsplineFollower."""

    def __init__(self, route, limits: VehicleLimits, params: PlannerParams | None = None):
        self.route = _check_route(route)
        self.limits = limits
        self.params = params if params is not None else PlannerParams()
        self.cruise = _cruise(limits, self.params)
        self.trajectory = GlobalTrajectory.through_waypoints(
            self.route, self.cruise, limits.max_accel, self.params.spacing
        )
        self.goal = self.route[-1].copy()
        self._global = Tracker(self.trajectory, self.cruise, limits.max_accel)
        self._limit = RateLimiter(limits.max_speed, limits.max_accel)
        self._done = False

    def _pre(self, t: float, position, velocity):
        """(p, v, early decision or None): sanitised state; 'done' or unusable input."""
        p = np.asarray(position, float).reshape(3)
        v = np.asarray(velocity, float).reshape(3)
        if not np.all(np.isfinite(v)):
            v = np.zeros(3)
        if not np.all(np.isfinite(p)):
            cmd = self._limit(t, np.zeros(3), v)
            return p, v, PlanDecision(cmd, mode="brake", detail={"bad_state": 1.0})
        dist = float(np.linalg.norm(self.goal - p))
        if self._done or dist <= self.params.goal_tolerance:
            self._done = True
            cmd = self._limit(t, np.zeros(3), v)
            return p, v, PlanDecision(cmd, mode="done", goal_reached=True,
                                      detail={"goal_distance": dist})
        return p, v, None

    def _track(self, p: np.ndarray) -> np.ndarray:
        v_ref, _ = self._global.reference(p)
        return self._global.stop_cap(v_ref, self.goal, p)


class BsplineFollower(_Base):
    """The paper's baseline: tracks the global B-spline, ignores obstacles."""

    name = "bspline"

    def plan(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> PlanDecision:
        p, v, early = self._pre(t, position, velocity)
        if early is not None:
            return early
        v_ref = self._track(p)
        cmd = self._limit(t, v_ref, v)
        return PlanDecision(cmd, mode="track",
                            detail={"progress": self._global.progress,
                                    "goal_distance": float(np.linalg.norm(self.goal - p))})


class VoscPlanner(_Base):
    """VOSC avoidance around a global cubic B-spline (Planner protocol, name "vosc").

    Every step: reference velocity from progress-based tracking of the active trajectory
    (the local replanning spline while one is active, else the global one); VOSC filter of
    that velocity against the sensed obstacles (`core.vosc.avoid`); on a threat, Algorithm 1
    replanning (at most every REPLAN_PERIOD s while threats remain): guidance time T = the
    smallest time to collision, insertion point at k R~ from the obstacle centre predicted
    at the closest approach, local B-spline from the current state through it back onto the
    global trajectory. Output clamped to max_speed and max_accel * (t - t_prev).
    """

    name = "vosc"

    def __init__(self, route, limits: VehicleLimits, params: PlannerParams | None = None):
        super().__init__(route, limits, params)
        self._z = risk_quantile(self.params.risk)
        self._local: Tracker | None = None
        self._rejoin_t = 0.0
        self._last_replan = -math.inf
        self.replans = 0

    # -- reference ------------------------------------------------------------------------

    def _reference(self, p: np.ndarray) -> tuple[np.ndarray, bool]:
        """(desired velocity, local trajectory active). Global progress always advances."""
        if self._local is not None:
            g = self._global
            g.progress = max(g.progress, g.nearest(p))
            v_ref, near = self._local.reference(p)
            drift = float(np.linalg.norm(near - p))
            if (not self._local.finished and drift <= DRIFT_LIMIT
                    and g.progress < self._rejoin_t):
                return self._global.stop_cap(v_ref, self.goal, p), True
            self._local = None
        return self._track(p), False

    # -- Algorithm 1 ----------------------------------------------------------------------

    def _replan(self, p: np.ndarray, v: np.ndarray, cones: Cones, av: Avoidance,
                detail: dict[str, float]) -> bool:
        thr = np.flatnonzero(cones.threat)
        v_star = av.velocity
        if len(thr) == 0 or float(np.linalg.norm(v_star)) < 0.2:
            return False
        i = int(thr[np.argmin(cones.ttc[thr])])
        t_guid = float(cones.ttc[i])
        detail["t_guidance"] = t_guid
        detail["t_change"] = float(np.linalg.norm(v_star - v)) / self.limits.max_accel
        # Closest approach under the new velocity (relative motion, obstacle i).
        d = cones.d[i]
        vr = v_star - cones.v_obs[i]
        vv = float(vr @ vr)
        if vv < 1e-12:
            return False
        t_ca = max(float(d @ vr) / vv, 0.0)
        if t_ca < MIN_INSERTION_TIME:
            return False
        rel = vr * t_ca - d  # vehicle relative to the obstacle centre at t_ca
        n_rel = float(np.linalg.norm(rel))
        if n_rel < 1e-6:
            rel = tangent_basis(cones.u[i : i + 1], vr[None])[0][0]
            n_rel = 1.0
        side = rel / n_rel
        vo = cones.v_obs[i]
        so = float(np.linalg.norm(vo))
        if so > 0.1 and float(-vo @ side) / so >= 0.5:
            side = -vo / so  # paper: opposite the obstacle's motion (when on the VOSC side)
        centre = p + d + vo * t_ca  # Eq. 28, predicted obstacle centre
        q = centre + self.params.expansion * cones.radius[i] * side  # Eq. 29
        # Rejoin the global trajectory past the obstacle, at the first point (0.5 s grid)
        # clear of every sensed obstacle by k R~ (obstacles moved at constant velocity).
        g = self.trajectory
        s0 = self._global.progress
        k = self.params.expansion
        t_c = float(g.nearest_time(centre, s0, g.duration))
        t_q = float(g.nearest_time(q, s0, g.duration))
        if t_q <= s0 + 1e-3 and t_c <= s0 + 1e-3:
            return False  # nothing ahead to go around: leave it to the velocity filter
        spare = k * cones.radius[i] / max(self.cruise, 1e-3)
        ts = np.minimum(max(t_c, t_q) + spare + 0.5 * np.arange(24), g.duration)
        pts = np.asarray(g.position(ts), float).reshape(-1, 3)
        ahead = (ts - s0)[:, None, None]
        obs_at = (p + cones.d)[None] + cones.v_obs[None] * ahead  # (K, N, 3)
        gap = np.linalg.norm(pts[:, None, :] - obs_at, axis=2) - k * cones.radius[None]
        clear = np.flatnonzero((gap > 0.0).all(axis=1)) if gap.size else np.arange(len(ts))
        t_join = float(ts[clear[0]] if len(clear) else ts[-1])
        # The insertion point itself must be clear of the other obstacles.
        if len(cones) > 1:
            gq = np.linalg.norm(q - (p + cones.d + cones.v_obs * t_ca), axis=1) - cones.radius
            if (np.delete(gq, i) <= 0.0).any():
                return False
        p_j = np.asarray(g.position(t_join), float)
        v_j = np.asarray(g.velocity(t_join), float)
        try:
            lt = local_bspline(p, clip_norm(v, self.limits.max_speed), q, p_j, v_j,
                               self.cruise, self.limits.max_accel)
        except ValueError:
            return False
        # Algorithm 1 keeps a local trajectory only if it clears every sensed obstacle
        # (constant-velocity prediction, R~ + buffer) along its own timing.
        ts = np.linspace(0.0, lt.duration, 33)
        path = np.asarray(lt.position(ts), float)
        obs_at = (p + cones.d)[None] + cones.v_obs[None] * ts[:, None, None]
        gap = np.linalg.norm(path[:, None, :] - obs_at, axis=2) - cones.radius[None] - BUFFER
        detail["local_min_gap"] = float(gap.min()) if gap.size else 0.0
        if gap.size and gap.min() < 0.0:
            return False
        self._local = Tracker(lt, max(self.cruise, float(np.linalg.norm(v_star))),
                              self.limits.max_accel, constant_speed=True)
        self._rejoin_t = t_join
        self.replans += 1
        detail.update({"insertion_x": float(q[0]), "insertion_y": float(q[1]),
                       "insertion_z": float(q[2]), "t_insertion": t_ca, "t_rejoin": t_join,
                       "local_duration": float(lt.duration)})
        return True

    def plan(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> PlanDecision:
        p, v, early = self._pre(t, position, velocity)
        if early is not None:
            return early
        v_ref, local = self._reference(p)
        lim, prm = self.limits, self.params
        cones = relative_cones(p, v_ref, obstacles, lim.body_radius, prm.margin, self._z,
                               lim.sensing_range, prm.horizon)
        av = avoid(v_ref, cones, lim.max_speed, prm.horizon, v_now=v, max_accel=lim.max_accel,
                   latency=LATENCY, buffer=BUFFER)
        detail: dict[str, float] = {
            "progress": self._global.progress,
            "local": float(local),
            "deflection_deg": math.degrees(av.deflection),
            "candidates": float(av.candidates),
            "obstacles": float(len(obstacles)),
        }
        if math.isfinite(av.min_ttc):
            detail["min_ttc"] = av.min_ttc
        replanned = False
        if av.mode != "free" and av.mode != "escape" and t - self._last_replan >= REPLAN_PERIOD:
            replanned = self._replan(p, v, cones, av, detail)
            if replanned:
                self._last_replan = t
        cmd = self._limit(t, av.velocity, v)
        mode = {"free": "track", "speed": "avoid"}.get(av.mode, av.mode)
        return PlanDecision(cmd, mode=mode, threats=av.threats, replanned=replanned,
                            detail=detail)
