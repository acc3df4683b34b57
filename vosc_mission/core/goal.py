"""When a real vehicle counts as arrived: the planner's tolerance, or a settled hover.

A real multicopter in hover wanders by tens of centimetres (wind, estimator noise; 0.3-0.5 m
measured on PX4 SITL with the SIH quadrotor), so a tolerance tight enough for the simulator
may never be met. The rule: arrived when within the planner's `goal_tolerance`, or when the
vehicle has stayed within `settle_radius` of the goal, slower than `settle_speed`, for
`settle_time` s, with the route flown to its end. Pure: time is an argument.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GoalRule:
    """Parameters of the arrival rule. Units: m, m/s, s."""

    tolerance: float = 0.3  # m, arrived at once within this (the planner's goal_tolerance)
    settle_radius: float = 1.0  # m, a settled hover within this counts too
    settle_speed: float = 0.5  # m/s, "settled" means slower than this
    settle_time: float = 1.5  # s the hover must last


class GoalMonitor:
    """Feeds (t, position, velocity, route flown) and answers "arrived?"."""

    def __init__(self, goal: np.ndarray, rule: GoalRule) -> None:
        self.goal = np.asarray(goal, float)
        self.rule = rule
        self._settled_since: float | None = None
        self.how: str | None = None  # "tolerance" or "settled" once arrived

    def update(self, t: float, position: np.ndarray, velocity: np.ndarray, route_flown: bool) -> bool:
        """True once arrived (s, m, m/s; `route_flown`: the planner reached the route's end)."""
        if self.how is not None:
            return True
        d = float(np.linalg.norm(self.goal - np.asarray(position, float)))
        if route_flown and d <= self.rule.tolerance:
            self.how = "tolerance"
            return True
        settled = (route_flown and d <= self.rule.settle_radius
                   and float(np.linalg.norm(velocity)) <= self.rule.settle_speed)
        if not settled:
            self._settled_since = None
            return False
        if self._settled_since is None:
            self._settled_since = t
        if t - self._settled_since >= self.rule.settle_time:
            self.how = "settled"
            return True
        return False
