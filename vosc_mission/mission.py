"""Mission YAML -> validated frozen objects. The one mission parser.

Owned by the mission work (issue 2): `load_mission` validates everything and raises
MissionError naming the file, the field and the value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vosc_mission.core.types import PlannerParams, VehicleLimits
from vosc_mission.core.world import World


class MissionError(ValueError):
    """A mission file that cannot be flown. str() is one line: file: field: problem (value)."""

    def __init__(self, source: str, field_path: str, message: str) -> None:
        self.source = source
        self.field = field_path
        self.message = message
        super().__init__(f"{source}: {field_path}: {message}")


@dataclass(frozen=True)
class ObstacleSpec:
    id: str
    position: np.ndarray  # (3,) m ENU at mission time 0
    velocity: np.ndarray  # (3,) m/s ENU, zeros = static
    radius: float  # m


@dataclass(frozen=True)
class RandomObstacles:
    """Generator of `count` moving spheres inside a box, bouncing off its walls."""

    count: int
    seed: int
    lower: np.ndarray  # (3,) m
    upper: np.ndarray  # (3,) m
    radius: float  # m
    speed_min: float  # m/s
    speed_max: float  # m/s


@dataclass(frozen=True)
class Perception:
    """What the mock's (or simulator's) perception reports about obstacles."""

    position_noise: float = 0.0  # m, std dev of the position noise per axis
    rate: float = 20.0  # Hz, track publication rate


@dataclass(frozen=True)
class Mission:
    name: str
    frame: str  # always "local_enu"
    vehicle: VehicleLimits
    route: np.ndarray  # (M, 3) m ENU, M >= 2, first = start
    obstacles: tuple[ObstacleSpec, ...] = ()
    random_obstacles: RandomObstacles | None = None
    planner: PlannerParams = field(default_factory=PlannerParams)
    perception: Perception = field(default_factory=Perception)
    geofence: tuple[np.ndarray, np.ndarray] | None = None  # (lower, upper) m ENU
    yaw: str | float = "travel"  # "travel" = along the velocity, or fixed ENU-heading deg
    source: str = "<memory>"

    def world(self, seed: int | None = None) -> World:
        """The obstacles' true motion; `seed` overrides random_obstacles.seed."""
        raise NotImplementedError  # filled in by the mission work


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file. Raises MissionError."""
    raise NotImplementedError  # filled in by the mission work
