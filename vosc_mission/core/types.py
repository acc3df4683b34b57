"""Plain data shared by the whole core: limits, parameters, obstacle batches, decisions.

Units: metres, seconds, m/s, m/s^2. Frame: local ENU (x east, y north, z up) unless a
name says otherwise. Obstacles travel as batches of numpy arrays, shape (N, 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from vosc_mission.core.tuning import (
    ApproachTuning,
    AvoidTuning,
    EscapeTuning,
    ReplanTuning,
    TrackingTuning,
    knob,
)


@dataclass(frozen=True)
class VehicleLimits:
    """What the vehicle can do and see."""

    max_speed: float  # m/s, bound on the norm of the velocity
    max_accel: float  # m/s^2, bound on the norm of the acceleration
    body_radius: float  # m, sphere enclosing the airframe
    sensing_range: float  # m, obstacles beyond this centre distance are unseen
    # m/s, the autopilot's per-axis box (PX4's MPC_Z_VEL_MAX_UP / _DN, MPC_XY_VEL_MAX, read
    # at connect; inf = none): the planner tests every velocity as PX4 will fly it
    max_climb: float = math.inf
    max_descent: float = math.inf
    max_horizontal: float = math.inf


@dataclass(frozen=True)
class PlannerParams:
    """VOSC planner tuning: the mission's `planner:` section, one tree of frozen records.
    The top-level fields are documented in docs/missions.md, the nested records
    (core.tuning) in docs/tuning.md."""

    risk: float = knob(0.05, "", "allowed collision probability eps in Eq. 7 "
                       "(z_(1-eps) quantile)", gt=0, le=0.5)
    margin: float = knob(0.1, "m", "added to obstacle + body radius before inflation",
                         ge=0, le=100.0)
    expansion: float = knob(1.5, "", "k > 1, insertion point distance factor (Sec. III-B)",
                            gt=1, le=10.0)
    spacing: float = knob(5.0, "m", "control point spacing dl of the global B-spline",
                          gt=0, le=1000.0)
    cruise_speed: float | None = knob(None, "m/s", "speed along the route; null = "
                                      "vehicle.max_speed (at most that)", gt=0,
                                      le=100.0)
    horizon: float = knob(10.0, "s", "threats whose time to collision exceeds this are "
                          "ignored", gt=0, le=1000.0)
    goal_tolerance: float = knob(0.3, "m", "goal reached within this distance", gt=0,
                                 le=100.0)
    replan: ReplanTuning = field(default_factory=ReplanTuning)
    avoid: AvoidTuning = field(default_factory=AvoidTuning)
    approach: ApproachTuning = field(default_factory=ApproachTuning)
    tracking: TrackingTuning = field(default_factory=TrackingTuning)
    escape: EscapeTuning = field(default_factory=EscapeTuning)


@dataclass(frozen=True)
class Obstacles:
    """A batch of N spherical obstacles at one instant (ENU).

    covariance: (N, 3, 3) relative-position covariance in m^2 (track + own position),
    or None when unknown (no inflation beyond PlannerParams.margin).
    """

    ids: tuple[str, ...]
    position: np.ndarray  # (N, 3) m
    velocity: np.ndarray  # (N, 3) m/s
    radius: np.ndarray  # (N,) m
    covariance: np.ndarray | None = None  # (N, 3, 3) m^2

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> Obstacles:
        return Obstacles((), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), None)

    def select(self, mask: np.ndarray) -> Obstacles:
        """The obstacles where the boolean mask (N,) is true."""
        ids = tuple(i for i, keep in zip(self.ids, mask, strict=True) if keep)
        cov = None if self.covariance is None else self.covariance[mask]
        return Obstacles(ids, self.position[mask], self.velocity[mask], self.radius[mask], cov)

    def within(self, point: np.ndarray, distance: float) -> Obstacles:
        """The obstacles whose centre lies within `distance` metres of `point`."""
        return self.select(np.linalg.norm(self.position - point, axis=1) <= distance)

    def with_own_covariance(self, own: np.ndarray | None) -> Obstacles:
        """The same obstacles with the vehicle's own position covariance `own` (3, 3) m^2
        (ENU) added to each one's: the relative position of a track given in the local
        frame carries both errors (independent). Unchanged when `own` is None or empty."""
        if own is None or len(self) == 0:
            return self
        own = np.asarray(own, float).reshape(3, 3)
        base = (np.zeros((len(self), 3, 3)) if self.covariance is None
                else np.asarray(self.covariance, float))
        return Obstacles(self.ids, self.position, self.velocity, self.radius, base + own)


@dataclass(frozen=True)
class PlanDecision:
    """One planner step's output."""

    velocity: np.ndarray  # (3,) commanded velocity, ENU m/s, within the limits
    mode: str = "track"  # track | avoid | brake | escape | done
    threats: int = 0  # number of obstacles whose cone contained the velocity
    replanned: bool = False  # a new local trajectory was made in this step
    goal_reached: bool = False
    detail: dict[str, float] = field(default_factory=dict)  # free-form numeric diagnostics


class Planner(Protocol):
    """Contract every planner (vosc and baselines) fulfils. Pure: time is an argument."""

    name: str

    def plan(
        self, t: float, position: np.ndarray, velocity: np.ndarray, obstacles: Obstacles
    ) -> PlanDecision:
        """Velocity command for the vehicle at `position`/`velocity` (ENU) at time t (s).

        `obstacles` are the ones the vehicle senses (already limited to the sensing range).
        """
        ...
