"""Route tracking shared by the planners, and the paper's baseline planner.

`RouteTracking` flies the route in full: progress follows the global trajectory leg by
leg (core.route), the goal counts only once the progress has reached the end of the
trajectory, waypoints may hold the vehicle (hover N s) and set the speed of their leg;
its output is limited to max_speed and max_accel. `BsplineFollower(route, limits,
params)` (name "bspline", the paper's baseline) tracks the global B-spline with it and
ignores obstacles; core.planner.VoscPlanner adds the VOSC avoidance.

Pure: time is an argument, no clocks, no I/O. ENU, m, s, m/s, m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.bspline import GlobalTrajectory
from vosc_mission.core.guidance import RateLimiter, approach_velocity, clip_norm, norm3
from vosc_mission.core.route import (
    SpeedPlan,
    WaypointSpec,
    acceptance_radii,
    global_tracker,
    specs_for,
    waypoint_times,
)
from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits

__all__ = ["BsplineFollower", "RouteTracking"]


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


class RouteTracking:
    """Route tracking and output limiting shared by VoscPlanner and BsplineFollower.

    waypoints: one WaypointSpec per route point (hold time, leg speed, acceptance
    radius), or None for the defaults (no holds, cruise speed, goal_tolerance at the goal).
    """

    takes_waypoints = True  # planners.make_planner passes the mission's waypoint specs

    def __init__(self, route, limits: VehicleLimits, params: PlannerParams | None = None,
                 waypoints: tuple[WaypointSpec, ...] | None = None):
        self.route = _check_route(route)
        self.limits = limits
        self.params = params if params is not None else PlannerParams()
        self.cruise = _cruise(limits, self.params)
        self.trajectory = GlobalTrajectory.through_waypoints(
            self.route, self.cruise, limits.max_accel, self.params.spacing
        )
        self.goal = self.route[-1].copy()
        trk = self.params.tracking
        self._global = global_tracker(self.trajectory, self.cruise, limits, gain=trk.gain,
                                      lead=trk.lead)
        self._limit = RateLimiter(limits.max_speed, limits.max_accel)
        self._done = False
        specs = specs_for(waypoints, len(self.route))
        g = self._global
        self.waypoint_t = waypoint_times(g, self.route)  # s along the global trajectory
        self._radii = acceptance_radii(specs, self.params.goal_tolerance)
        self.goal_tolerance = float(self._radii[-1])
        s_wp = np.array([g.arc_at(x) for x in self.waypoint_t])
        legs = np.array([self.cruise if w.speed is None else min(w.speed, self.cruise)
                         for w in specs])
        self._speeds = SpeedPlan(s_wp, legs, limits.max_accel, self.cruise)
        self._holds = [(i, float(w.hold_s)) for i, w in enumerate(specs[:-1]) if w.hold_s > 0]
        self._hold_since: float | None = None  # s, arrival at the pending hold

    def _pending_hold(self) -> tuple[int, float] | None:
        """(waypoint index, hold s) of the next hold not yet flown, or None."""
        return self._holds[0] if self._holds else None

    def _pre(self, t: float, position, velocity):
        """(p, v, early decision or None): sanitised state; unusable input brakes.

        Once the progress has reached the end of the global trajectory (its last
        approach.final_time s, every hold flown) and the vehicle is within the goal's acceptance
        radius (goal_tolerance), the planner latches `done`; `_done_decision` then holds
        the goal (final approach velocity, ramped within max_accel). Being near the goal
        earlier (a route that ends where it starts) is not the goal.
        """
        p = np.asarray(position, float).reshape(3)
        v = np.asarray(velocity, float).reshape(3)
        fin = math.isfinite
        v0, v1, v2 = v.tolist()
        if not (fin(v0) and fin(v1) and fin(v2)):
            v = np.zeros(3)
        p0, p1, p2 = p.tolist()
        if not (fin(p0) and fin(p1) and fin(p2)):
            cmd = self._limit(t, np.zeros(3), v)
            return p, v, PlanDecision(cmd, mode="brake", detail={"bad_state": 1.0})
        self._advance(t, p)
        g = self._global
        if (not self._holds and g.progress >= g.duration - self.params.approach.final_time
                and norm3(self.goal - p) <= self.goal_tolerance):
            self._done = True
        return p, v, None

    @property
    def route_flown(self) -> bool:
        """The global trajectory has been followed to its final approach, every hold flown
        (or the goal latched)."""
        g = self._global
        return self._done or (g.progress >= g.duration - self.params.approach.final_time
                              and self._pending_hold() is None)

    def _advance(self, t: float, p: np.ndarray) -> None:
        """Global progress: the nearest point ahead along the route (Tracker.follow),
        never past a hold not yet flown."""
        g = self._global
        if g.duration <= 0.0:
            return
        near = g.nearest(p, t)
        hold = self._pending_hold()
        if hold is not None:
            near = min(near, float(self.waypoint_t[hold[0]]))
        g.progress = max(g.progress, near)

    def _hold(self, p: np.ndarray) -> np.ndarray:
        """Velocity (m/s) that flies the vehicle back onto the goal and holds it there."""
        return approach_velocity(self.goal, p, self.cruise, self.limits.max_accel,
                                 self.params.approach.gain)

    def _done_decision(self, t: float, p: np.ndarray, v: np.ndarray,
                       target: np.ndarray | None = None) -> PlanDecision:
        cmd = self._limit(t, self._hold(p) if target is None else target, v)
        return PlanDecision(cmd, mode="done", goal_reached=True,
                            detail={"goal_distance": float(np.linalg.norm(self.goal - p))})

    def _cap(self, v: np.ndarray) -> np.ndarray:
        """`v` capped at the speed the route allows at the progress (core.route.SpeedPlan:
        the leg's speed, braking at half of max_accel for slower legs, holds and the goal)."""
        g = self._global
        hold = self._pending_hold()
        cap = self._speeds.cap(g.arc_at(g.progress), None if hold is None else hold[0])
        return clip_norm(v, cap + 1e-9)

    def _final(self, t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        """Direct-approach velocity (m/s) at a hold waypoint or at the goal, else None.

        A hold: from approach.hold_approach m (along the path) before the waypoint,
        straight at it; the hold time runs from the first moment within its acceptance
        radius at less than approach.hold_speed (hovering); once over, tracking goes on.
        The goal: once less than approach.final_time s of the global trajectory is left.

        Tracking alone stalls short of the goal: the trajectory ends at rest, so its
        feed-forward read `lead` s ahead is zero in the last `lead` s (0.5 a lead^2, about
        0.2-0.4 m before the goal) and the correction toward the nearest point, which is
        the vehicle itself, is zero too. The direct approach (`approach_velocity`) also
        brings the vehicle back when an avoidance pushed it off after the end.
        """
        g = self._global
        ap = self.params.approach
        hold = self._pending_hold()
        if hold is not None:
            i, hold_s = hold
            wp = self.route[i]
            close = norm3(wp - p) <= self._radii[i]
            to_go = g.arc_at(float(self.waypoint_t[i])) - g.arc_at(g.progress)
            if close or self._hold_since is not None or to_go <= ap.hold_approach:
                if self._hold_since is None and close and norm3(v) <= ap.hold_speed:
                    self._hold_since = float(t)
                if self._hold_since is None or t - self._hold_since < hold_s:
                    return approach_velocity(wp, p, self.cruise, self.limits.max_accel,
                                             ap.gain)
                self._holds.pop(0)  # held: go on along the route
                self._hold_since = None
                return None
            return None
        if g.progress >= g.duration - ap.final_time:
            return self._hold(p)
        return None

    def _track(self, t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        fin = self._final(t, p, v)
        if fin is not None:
            return fin
        v_ref, _ = self._global.reference(p, t)
        return self._cap(v_ref)


class BsplineFollower(RouteTracking):
    """The paper's baseline: tracks the global B-spline, ignores obstacles."""

    name = "bspline"

    def plan(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> PlanDecision:
        p, v, early = self._pre(t, position, velocity)
        if early is not None:
            return early
        if self._done:
            return self._done_decision(t, p, v)
        v_ref = self._track(t, p, v)
        cmd = self._limit(t, v_ref, v)
        return PlanDecision(cmd, mode="track",
                            detail={"progress": self._global.progress,
                                    "goal_distance": float(np.linalg.norm(self.goal - p))})
