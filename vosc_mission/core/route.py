"""The route as flown: per-waypoint attributes, where each waypoint lies along the global
trajectory, the speed the route allows at a given progress, and waypoint passage.

Pure: time is an argument, no clocks, no I/O. ENU, m, s, m/s, m/s^2. Progress is measured
along the global trajectory (arc length, m), as `Tracker.follow` keeps it: on the leg being
flown, so a route that comes back (out-and-back, loops, figure eights, hairpins) is flown
in full and a waypoint is passed only when its turn comes.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vosc_mission.core.bspline import GlobalTrajectory
from vosc_mission.core.guidance import Tracker
from vosc_mission.core.types import PlannerParams, VehicleLimits

DEFAULT_ACCEPTANCE = 1.0  # m, acceptance radius of a waypoint other than the goal
PASS_MARGIN = 1.0  # m along the route: a waypoint is looked for from R + this before it
FOLLOW_REACH = 0.5  # m, look-ahead of the progress search beyond max_speed x elapsed time


@dataclass(frozen=True)
class WaypointSpec:
    """What a mission says about one waypoint besides its position (None: the default)."""

    hold_s: float = 0.0  # s, hover at the waypoint this long before going on
    speed: float | None = None  # m/s on the leg starting here (None: cruise speed)
    acceptance_radius: float | None = None  # m (None: goal_tolerance for the goal, else
    #                                          DEFAULT_ACCEPTANCE)


def specs_for(waypoints: Sequence[WaypointSpec] | None, n: int) -> tuple[WaypointSpec, ...]:
    """`waypoints` checked to be one per waypoint; defaults for all when None or empty."""
    if not waypoints:
        return (WaypointSpec(),) * n
    if len(waypoints) != n:
        raise ValueError(f"waypoints: expected {n} specs (one per waypoint), got {len(waypoints)}")
    return tuple(waypoints)


def acceptance_radii(specs: Sequence[WaypointSpec], goal_tolerance: float) -> np.ndarray:
    """Acceptance radius (m) of every waypoint; the goal's defaults to goal_tolerance."""
    n = len(specs)
    return np.array([s.acceptance_radius if s.acceptance_radius is not None
                     else (goal_tolerance if i == n - 1 else DEFAULT_ACCEPTANCE)
                     for i, s in enumerate(specs)], float)


def global_tracker(trajectory: GlobalTrajectory, cruise: float,
                   limits: VehicleLimits, gain: float = 1.2, lead: float = 0.3) -> Tracker:
    """Tracker of the global trajectory whose progress follows the route (`Tracker.follow`,
    look-ahead FOLLOW_REACH + max_speed x elapsed time); gain (1/s) and lead (s): the
    planner's tracking tuning (core.tuning.TrackingTuning)."""
    return Tracker(trajectory, cruise, limits.max_accel, gain=gain, lead=lead,
                   reach=FOLLOW_REACH, speed_bound=limits.max_speed)


def waypoint_times(tracker: Tracker, route: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Time (s) along the tracker's trajectory at which it passes each waypoint, in order.

    The trajectory interpolates the route: waypoint i is the first point, after waypoint
    i - 1, within a millimetre (plus the trajectory's merge tolerance for crowded
    waypoints) of it, refined to the bottom of that dip; the nearest point after waypoint
    i - 1 when none is that close. The first waypoint is at 0, the last at the end.
    """
    route = np.asarray(route, float).reshape(-1, 3)
    n = len(route)
    out = np.zeros(n)
    if n == 0 or tracker.duration <= 0.0:
        return out
    out[-1] = tracker.duration
    pos, ab, den, times = tracker.pos, tracker._ab, tracker._den, tracker.times
    tol = 1e-3 + 8e-5 * float(tracker.arc[-1])
    j = 0
    for i in range(1, n - 1):
        q = route[i]
        found = None
        best = (math.inf, j, 0.0)
        for j0 in range(j, len(ab), chunk):
            d = ab[j0:j0 + chunk]
            a = pos[j0:j0 + len(d)]
            f = np.clip(np.einsum("ij,ij->i", q - a, d) / den[j0:j0 + chunk], 0.0, 1.0)
            dist = np.linalg.norm(a + f[:, None] * d - q, axis=1)
            k = int(np.argmin(dist))
            if dist[k] < best[0]:
                best = (float(dist[k]), j0 + k, float(f[k]))
            close = np.flatnonzero(dist <= tol)
            if len(close):
                k = int(close[0])
                while k + 1 < len(dist) and dist[k + 1] < dist[k]:
                    k += 1
                found = (j0 + k, float(f[k]))
                break
        jj, ff = found if found is not None else best[1:]
        out[i] = times[jj] + ff * (times[jj + 1] - times[jj])
        j = jj
    return np.maximum.accumulate(out)


class SpeedPlan:
    """Speed (m/s) the route allows at a progress s (m along the path): the leg's speed,
    and low enough that half of max_accel still brings the vehicle down to every slower
    leg, to a rest at every pending hold and at the goal: min over them of
    sqrt(v_k^2 + a (s_k - s)) (the goal and holds: v_k = 0)."""

    def __init__(self, s_wp: np.ndarray, leg_speed: np.ndarray, max_accel: float,
                 cruise: float) -> None:
        self.s_wp = np.asarray(s_wp, float).tolist()  # (M,) m along the path
        self.leg_speed = np.asarray(leg_speed, float).tolist()  # (M,) m/s, leg from k
        self.max_accel = float(max_accel)
        self.horizon = float(cruise) ** 2 / max(self.max_accel, 1e-9) + 1.0  # m

    def cap(self, s: float, hold_at: int | None = None) -> float:
        """Speed cap (m/s) at progress s (m); hold_at: index of the next pending hold."""
        sw, a = self.s_wp, self.max_accel
        n = len(sw)
        i = min(max(bisect.bisect_right(sw, s) - 1, 0), n - 1)
        cap = self.leg_speed[i] if i < n - 1 else 0.0
        for k in range(i + 1, n):
            d = max(sw[k] - s, 0.0)
            if d > self.horizon:
                break
            v_k = 0.0 if (k == n - 1 or k == hold_at) else self.leg_speed[k]
            cap = min(cap, math.sqrt(v_k * v_k + a * d))
        if i == n - 1 or hold_at == i:
            cap = 0.0
        d_end = max(sw[-1] - s, 0.0)
        return min(cap, math.sqrt(a * d_end)) if d_end <= self.horizon else cap


class WaypointPassage:
    """Waypoint passage, in order, fed with (t s, position m, progress m along the path).

    Waypoint i is looked for once the earlier ones are settled and the progress is within
    R_i + PASS_MARGIN before its place on the path; it is passed at the first time the
    vehicle is within its acceptance radius R_i, missed once the progress is more than
    R_i + PASS_MARGIN past it (the closest distance is kept either way). The goal is never
    missed, only reached or not (yet).
    """

    def __init__(self, route: np.ndarray, s_wp: np.ndarray, radii: np.ndarray,
                 margin: float = PASS_MARGIN) -> None:
        self.route = np.asarray(route, float).reshape(-1, 3)
        self.s_wp = np.asarray(s_wp, float)
        self.radii = np.asarray(radii, float)
        self.margin = float(margin)
        n = len(self.route)
        self.status = ["not_reached"] * n
        self.t_passed: list[float | None] = [None] * n
        self.closest = [math.inf] * n
        self.t_closest: list[float | None] = [None] * n
        self.next = 0  # index of the waypoint looked for

    def update(self, t: float, position: np.ndarray, progress: float) -> None:
        """Account for the vehicle at `position` (m) at time t (s), progress (m)."""
        p = np.asarray(position, float).reshape(3)
        n = len(self.route)
        while self.next < n:
            i = self.next
            r = float(self.radii[i])
            if progress < self.s_wp[i] - r - self.margin:
                return
            d = float(np.linalg.norm(p - self.route[i]))
            if d < self.closest[i]:
                self.closest[i], self.t_closest[i] = d, float(t)
            if d <= r:
                self.status[i], self.t_passed[i] = "passed", float(t)
            elif i < n - 1 and progress > self.s_wp[i] + r + self.margin:
                self.status[i] = "missed"
            else:
                return
            self.next += 1

    def arrive(self, t: float) -> None:
        """The vehicle arrived at the goal at t (s) by an arrival rule wider than the goal's
        acceptance radius (core.goal's settled hover): the goal counts as passed then, once
        every other waypoint was passed or missed (idempotent)."""
        n = len(self.route)
        if self.next == n - 1 and self.status[-1] != "passed":
            self.status[-1], self.t_passed[-1] = "passed", float(t)
            self.next = n

    @property
    def goal_reached(self) -> bool:
        """The goal was reached after every other waypoint was passed or missed."""
        return self.status[-1] == "passed"

    def records(self) -> list[dict]:
        """One plain dict per waypoint, in route order: index, position (m), status
        (passed | missed | not_reached), t_s (passage time), closest_m, closest_t_s."""
        out = []
        for i, q in enumerate(self.route):
            c = self.closest[i]
            out.append({"index": i, "position": [round(float(x), 3) for x in q],
                        "status": self.status[i], "t_s": self.t_passed[i],
                        "closest_m": None if not math.isfinite(c) else round(c, 3),
                        "closest_t_s": self.t_closest[i]})
        return out


class RouteMonitor:
    """Independent judge of a flight along a route: its own progress along the mission's
    global trajectory (`Tracker.follow`) and the waypoint passage. Feed `update(t, p)`."""

    def __init__(self, route: np.ndarray, limits: VehicleLimits,
                 params: PlannerParams | None = None,
                 waypoints: Sequence[WaypointSpec] | None = None) -> None:
        params = params if params is not None else PlannerParams()
        route = np.asarray(route, float).reshape(-1, 3)
        cruise = float(min(params.cruise_speed or limits.max_speed, limits.max_speed))
        traj = GlobalTrajectory.through_waypoints(route, cruise, limits.max_accel,
                                                  params.spacing)
        self.tracker = global_tracker(traj, cruise, limits)
        specs = specs_for(waypoints, len(route))
        times = waypoint_times(self.tracker, route)
        self.passage = WaypointPassage(route, [self.tracker.arc_at(x) for x in times],
                                       acceptance_radii(specs, params.goal_tolerance))

    @property
    def progress_m(self) -> float:
        """Progress (m) along the global trajectory."""
        return self.tracker.arc_at(self.tracker.progress)

    def update(self, t: float, position: np.ndarray) -> None:
        """Advance the progress and the passage for the vehicle at `position` (m), t (s)."""
        tr = self.tracker
        tr.progress = max(tr.progress, tr.nearest(position, t))
        self.passage.update(t, position, self.progress_m)

    def arrive(self, t: float) -> None:
        """The service's arrival rule said "arrived" at t (s): WaypointPassage.arrive."""
        self.passage.arrive(t)

    @property
    def goal_reached(self) -> bool:
        return self.passage.goal_reached

    def records(self) -> list[dict]:
        return self.passage.records()
