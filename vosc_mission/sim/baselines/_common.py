"""Pieces shared by the baseline planners: route guidance and the command limiter.

Units: metres, seconds, m/s, m/s^2; frame ENU. Pure numpy, time is an argument.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.types import PlanDecision, PlannerParams, VehicleLimits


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
    the limits), sampled once every `resolution` seconds at construction so that a step
    costs one windowed nearest-sample search (no spline evaluation per step). Progress along
    the path is kept monotone; the carrot is `lookahead` seconds of path further. Speed =
    cruise speed, reduced near the goal so that the vehicle can stop with its max
    acceleration (v = sqrt(a_max * distance), i.e. braking at half of a_max).
    """

    def __init__(
        self,
        route: np.ndarray,
        limits: VehicleLimits,
        params: PlannerParams,
        lookahead: float = 0.8,  # s of path ahead of the nearest point
        resolution: float = 0.02,  # s between path samples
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
        self._times, self._points = _sampled_path(
            route, self.cruise, limits.max_accel, params.spacing, resolution
        )
        self._res = resolution
        self._window = int(math.ceil(max(4.0 * lookahead, 2.0) / resolution))
        self._ahead = int(round(lookahead / resolution))
        self._i = 0  # index of the progress sample

    def distance_to_goal(self, position: np.ndarray) -> float:
        return float(np.linalg.norm(self.goal - position))

    def carrot(self, position: np.ndarray) -> np.ndarray:
        """The look-ahead point (m) for a vehicle at `position`; advances the progress."""
        pts = self._points[self._i : self._i + self._window + 1]
        d2 = np.einsum("ij,ij->i", pts - position, pts - position)
        self._i += int(np.argmin(d2))
        return self._points[min(self._i + self._ahead, len(self._points) - 1)]

    def preferred(self, position: np.ndarray) -> np.ndarray:
        """Preferred velocity (m/s) toward the carrot, slowed near the goal."""
        position = np.asarray(position, float)
        c = self.carrot(position)
        dist_goal = self.distance_to_goal(position)
        speed = min(self.cruise, math.sqrt(max(self.limits.max_accel * dist_goal, 0.0)))
        if dist_goal < self.cruise * self.lookahead:
            c = self.goal  # last stretch: head for the goal itself
        d = c - position
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            d = self.goal - position
            n = float(np.linalg.norm(d))
            if n < 1e-9:
                return np.zeros(3)
        return d / n * speed


def step_start(
    limiter: CommandLimiter, guide: RouteGuide, goal_tolerance: float,
    t: float, position: np.ndarray, velocity: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, PlanDecision | None]:
    """The opening of every baseline step: sanitise the state (ENU m, m/s), the time step
    dt (s) and the limiter's reference velocity; brake on a non-finite position, stop at
    the goal. Returns (p, v, dt, ref, decision); decision is set when the step ends here."""
    p = np.asarray(position, float).reshape(3)
    v = np.asarray(velocity, float).reshape(3)
    if not np.all(np.isfinite(v)):
        v = np.zeros(3)
    dt = limiter.dt(t)
    ref = limiter.reference(v)
    early = None
    if not np.all(np.isfinite(p)):
        early = PlanDecision(limiter.limit(np.zeros(3), ref, dt), mode="brake")
    elif guide.distance_to_goal(p) <= goal_tolerance:
        early = PlanDecision(limiter.limit(np.zeros(3), ref, dt), mode="done", goal_reached=True)
    if early is not None:
        limiter.commit(t, early.velocity)
    return p, v, dt, ref, early


def _sampled_path(route, cruise, max_accel, spacing, resolution):
    """(times (G,) s, points (G, 3) m) along the global B-spline, or along the polyline
    at cruise speed when core.bspline is not available."""
    try:
        from vosc_mission.core.bspline import GlobalTrajectory
    except ModuleNotFoundError as exc:  # only the missing module, not a broken one
        if exc.name != "vosc_mission.core.bspline":
            raise
        seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)]) / cruise
        times = np.arange(0.0, cum[-1] + resolution, resolution)
        times[-1] = min(times[-1], cum[-1])
        pts = np.stack([np.interp(times, cum, route[:, j]) for j in range(3)], axis=1)
        return times, pts
    traj = GlobalTrajectory.through_waypoints(route, cruise, max_accel, spacing)
    times = np.arange(0.0, traj.duration + resolution, resolution)
    times[-1] = min(times[-1], traj.duration)
    return times, np.asarray(traj.position(times), float).reshape(-1, 3)
