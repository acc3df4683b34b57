"""Pieces shared by the baseline planners: route guidance and the command limiter.

Units: metres, seconds, m/s, m/s^2; frame ENU. Pure numpy, time is an argument.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.types import PlannerParams, VehicleLimits


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """`v` (3,) scaled down so that |v| <= limit (unchanged when already inside)."""
    n = float(np.linalg.norm(v))
    if not math.isfinite(n):
        return np.zeros(3)
    if n > limit:
        return v * (limit / n)
    return v


def clip_norms(v: np.ndarray, limit: float) -> np.ndarray:
    """Rows of `v` (K, 3) scaled down so that every |row| <= limit."""
    n = np.linalg.norm(v, axis=1)
    scale = np.where(n > limit, limit / np.maximum(n, 1e-12), 1.0)
    return v * scale[:, None]


class CommandLimiter:
    """Keeps successive velocity commands within max speed and max acceleration.

    The reference velocity is the previous command (a velocity-controlled vehicle follows
    its command with a short lag), or the measured velocity on the first call. The next
    command differs from it by at most max_accel * dt, dt = time since the previous
    plan() call (s), `default_dt` on the first call or when time did not advance, and at
    most `max_dt` so that a long pause does not allow a velocity jump.
    """

    def __init__(self, limits: VehicleLimits, default_dt: float = 0.02, max_dt: float = 0.25):
        self.limits = limits
        self.default_dt = default_dt
        self.max_dt = max_dt
        self._last_t: float | None = None
        self._last_cmd: np.ndarray | None = None

    def dt(self, t: float) -> float:
        """Time step (s) since the previous command, clamped to (0, max_dt]."""
        if self._last_t is None or not math.isfinite(t) or t <= self._last_t:
            return self.default_dt
        return min(t - self._last_t, self.max_dt)

    def reference(self, velocity: np.ndarray) -> np.ndarray:
        """Velocity (m/s) the next command is limited around, inside the speed ball."""
        ref = self._last_cmd if self._last_cmd is not None else np.asarray(velocity, float)
        if not np.all(np.isfinite(ref)):
            ref = np.zeros(3)
        return clip_norm(ref.copy(), self.limits.max_speed)

    def limit(self, target: np.ndarray, ref: np.ndarray, dt: float) -> np.ndarray:
        """`target` moved into the speed ball, then at most max_accel*dt away from `ref`."""
        target = np.asarray(target, float)
        if not np.all(np.isfinite(target)):
            target = ref
        target = clip_norm(target, self.limits.max_speed)
        step = clip_norm(target - ref, self.limits.max_accel * dt)
        # ref and target are in the (convex) speed ball, so is every point between them.
        return ref + step

    def commit(self, t: float, command: np.ndarray) -> None:
        """Remember the command sent at time t (s)."""
        if math.isfinite(t) and (self._last_t is None or t > self._last_t):
            self._last_t = t
        self._last_cmd = np.array(command, float)


class RouteGuide:
    """Preferred velocity along the route: a look-ahead point ("carrot") on the path.

    Follows the global B-spline (core.bspline.GlobalTrajectory, time-parametrised within
    the limits) by its nearest point, progress kept monotone; the carrot is `lookahead`
    seconds further along it. Speed = cruise speed, reduced near the goal so that the
    vehicle can stop with half its max acceleration.
    """

    def __init__(
        self,
        route: np.ndarray,
        limits: VehicleLimits,
        params: PlannerParams,
        lookahead: float = 0.8,
    ) -> None:
        route = np.asarray(route, float).reshape(-1, 3)
        if len(route) < 2:
            raise ValueError(f"route: need at least 2 waypoints, got {len(route)}")
        self.limits = limits
        self.params = params
        self.goal = route[-1].copy()
        cruise = params.cruise_speed if params.cruise_speed is not None else limits.max_speed
        self.cruise = float(min(cruise, limits.max_speed))
        self.lookahead = lookahead
        self._traj = _global_trajectory(route, self.cruise, limits.max_accel, params.spacing)
        self._progress = 0.0  # s along the trajectory (or m along the polyline)
        if self._traj is None:
            self._poly = _Polyline(route)
        else:
            self._poly = None

    def distance_to_goal(self, position: np.ndarray) -> float:
        return float(np.linalg.norm(self.goal - position))

    def carrot(self, position: np.ndarray) -> np.ndarray:
        """The look-ahead point (m) for a vehicle at `position`; advances the progress."""
        if self._traj is not None:
            tr = self._traj
            hi = min(self._progress + max(4.0 * self.lookahead, 2.0), tr.duration)
            t_near = float(tr.nearest_time(position, self._progress, hi))
            self._progress = max(self._progress, t_near)
            t_c = min(self._progress + self.lookahead, tr.duration)
            return np.asarray(tr.position(t_c), float).reshape(3)
        poly = self._poly
        s_near = poly.nearest(position, self._progress, self._progress + 4.0 * self.cruise)
        self._progress = max(self._progress, s_near)
        return poly.point(self._progress + self.lookahead * self.cruise)

    def preferred(self, position: np.ndarray) -> np.ndarray:
        """Preferred velocity (m/s) toward the carrot, slowed near the goal."""
        position = np.asarray(position, float)
        c = self.carrot(position)
        dist_goal = self.distance_to_goal(position)
        speed = min(self.cruise, math.sqrt(max(self.limits.max_accel * dist_goal, 0.0)))
        d = c - position
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            d = self.goal - position
            n = float(np.linalg.norm(d))
            if n < 1e-9:
                return np.zeros(3)
        if dist_goal < self.cruise * self.lookahead:
            # last stretch: head for the goal itself, speed proportional to distance
            d = self.goal - position
            n = max(float(np.linalg.norm(d)), 1e-9)
        return d / n * speed


def _global_trajectory(route, cruise, max_accel, spacing):
    """GlobalTrajectory through the route, or None when core.bspline is not available."""
    try:
        from vosc_mission.core.bspline import GlobalTrajectory
    except ModuleNotFoundError as exc:  # only the missing module, not a broken one
        if exc.name != "vosc_mission.core.bspline":
            raise
        return None
    return GlobalTrajectory.through_waypoints(route, cruise, max_accel, spacing)


class _Polyline:
    """Arc-length parametrised polyline through the waypoints (m)."""

    def __init__(self, route: np.ndarray) -> None:
        self.pts = route
        seg = np.diff(route, axis=0)
        self.seg = seg
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])

    def point(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.length)
        i = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg) - 1))
        frac = (s - self.cum[i]) / max(self.seg_len[i], 1e-12)
        return self.pts[i] + self.seg[i] * frac

    def nearest(self, p: np.ndarray, s_lo: float, s_hi: float) -> float:
        """Arc length (m) of the point of the polyline nearest to p with s in [s_lo, s_hi]."""
        rel = p - self.pts[:-1]
        u = np.einsum("ij,ij->i", rel, self.seg) / np.maximum(self.seg_len**2, 1e-12)
        s = self.cum[:-1] + np.clip(u, 0.0, 1.0) * self.seg_len
        s = np.clip(s, s_lo, min(s_hi, self.length))
        pts = np.array([self.point(x) for x in s])
        return float(s[int(np.argmin(np.linalg.norm(pts - p, axis=1)))])
