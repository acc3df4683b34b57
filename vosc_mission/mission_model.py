"""The mission model: frozen, validated objects (read-only numpy arrays; m, m/s, m/s^2,
local ENU), the documented limits of every field, MissionError, and the obstacles' true
motion (`Mission.world`, with the random obstacles' generator)."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vosc_mission.core.route import WaypointSpec
from vosc_mission.core.types import PlannerParams, VehicleLimits
from vosc_mission.core.world import World

# ---------------------------------------------------------------- limits (documented)
MAX_FILE_BYTES = 1 << 20  # 1 MiB: a mission is a few kB; anything bigger is a mistake
MAX_DEPTH = 16  # YAML nesting depth
MAX_EVENTS = 200_000  # YAML parse events (nodes); 10000 waypoints + 1000 obstacles need ~75k
MAX_COORD = 1e5  # m, |coordinate| bound (100 km from the local origin)
MAX_SPEED = 100.0  # m/s, vehicle and obstacle speed bound
MAX_ACCEL = 100.0  # m/s^2 (about 10 g)
MAX_RADIUS = 1000.0  # m, obstacle radius bound
MAX_BODY_RADIUS = 20.0  # m
MAX_RANGE = 10000.0  # m, sensing range bound
MAX_WAYPOINTS = 10000
MAX_OBSTACLES = 1000  # listed obstacles, and random obstacles, each
MIN_LEG = 0.01  # m, consecutive waypoints closer than this are a mistake
MAX_HOLD_S = 3600.0  # s, hold time at one waypoint
MAX_ACCEPTANCE = 100.0  # m, acceptance radius of one waypoint
RANDOM_CLEARANCE = 0.5  # m, extra gap between random obstacles and start/goal at t = 0
MIN_FREE_FRACTION = 0.02  # random box: share of it that must be away from start/goal
FRAMES = ("local_enu", "geodetic")  # geodetic: converted to local_enu about `home` at load

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9 _.\-]{0,79}$")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,63}$")


class MissionError(ValueError):
    """A mission file that cannot be flown. str() is one line: file: field: problem (value)."""

    def __init__(self, source: str, field_path: str, message: str) -> None:
        self.source = _one_line(source)
        self.field = _one_line(field_path)
        self.message = _one_line(message)
        super().__init__(f"{self.source}: {self.field}: {self.message}")


def _one_line(text: str) -> str:
    """Printable single-line text (control characters escaped)."""
    text = str(text)
    if text.isprintable():
        return text
    return text.encode("unicode_escape", "backslashreplace").decode("ascii")


def _eq(a: Any, b: Any) -> bool:
    """Structural equality that understands numpy arrays and dataclasses."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            return False
        return all(
            _eq(getattr(a, f.name), getattr(b, f.name))
            for f in dataclasses.fields(a)
            if f.name != "source"
        )
    if isinstance(a, (tuple, list)):
        return (
            isinstance(b, (tuple, list))
            and len(a) == len(b)
            and all(_eq(x, y) for x, y in zip(a, b, strict=True))
        )
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    num = (int, float, np.integer, np.floating)
    if isinstance(a, num) and isinstance(b, num):
        return not isinstance(a, bool) and not isinstance(b, bool) and bool(a == b)
    return type(a) is type(b) and bool(a == b)


def _frozen(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class ObstacleSpec:
    id: str
    position: np.ndarray  # (3,) m ENU at mission time 0
    velocity: np.ndarray  # (3,) m/s ENU, zeros = static
    radius: float  # m

    __eq__ = _eq

    @property
    def static(self) -> bool:
        return not bool(np.any(self.velocity))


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

    __eq__ = _eq


@dataclass(frozen=True)
class Perception:
    """What the mock's (or simulator's) perception reports about obstacles."""

    position_noise: float = 0.0  # m, std dev of the position noise per axis
    rate: float = 20.0  # Hz, track publication rate


@dataclass(frozen=True)
class Mission:
    name: str
    frame: str  # always "local_enu" (a geodetic file is converted at load)
    vehicle: VehicleLimits
    route: np.ndarray  # (M, 3) m ENU, M >= 2, first = start
    waypoints: tuple[WaypointSpec, ...] = ()  # one per route point; () = all defaults
    obstacles: tuple[ObstacleSpec, ...] = ()
    random_obstacles: RandomObstacles | None = None
    planner: PlannerParams = field(default_factory=PlannerParams)
    perception: Perception = field(default_factory=Perception)
    geofence: tuple[np.ndarray, np.ndarray] | None = None  # (lower, upper) m ENU
    yaw: str | float = "travel"  # "travel" = along the velocity, or fixed ENU-heading deg
    home: np.ndarray | None = None  # (3,) lat deg, lon deg, alt m: the local origin, if known
    source: str = "<memory>"

    __eq__ = _eq  # `source` (where it was read from) is not part of equality

    @property
    def start(self) -> np.ndarray:
        """(3,) m ENU, the first waypoint."""
        return self.route[0]

    @property
    def goal(self) -> np.ndarray:
        """(3,) m ENU, the last waypoint."""
        return self.route[-1]

    @property
    def obstacle_count(self) -> int:
        """Listed plus random obstacles."""
        rnd = self.random_obstacles.count if self.random_obstacles is not None else 0
        return len(self.obstacles) + rnd

    def with_seed(self, seed: int) -> Mission:
        """The same mission with random_obstacles.seed replaced (no-op without a generator)."""
        if self.random_obstacles is None:
            return self
        seed = _check_seed(seed)
        return dataclasses.replace(
            self, random_obstacles=dataclasses.replace(self.random_obstacles, seed=seed)
        )

    def world(self, seed: int | None = None) -> World:
        """The obstacles' true motion; `seed` overrides random_obstacles.seed.

        Listed obstacles fly freely at constant velocity (omitted velocity = static).
        Random obstacles start uniformly inside the generator's box shrunk by their radius,
        never within radius + body_radius + 0.5 m of the start or goal, move in uniformly
        random 3D directions at speeds uniform in [speed_min, speed_max] and bounce off
        the box walls (their centres stay in the shrunk box). Deterministic per seed.
        """
        listed = World.free(
            tuple(o.id for o in self.obstacles),
            np.array([o.position for o in self.obstacles], float).reshape(-1, 3),
            np.array([o.velocity for o in self.obstacles], float).reshape(-1, 3),
            np.array([o.radius for o in self.obstacles], float),
        )
        world = listed
        if self.random_obstacles is not None and self.random_obstacles.count > 0:
            spec = self.random_obstacles
            use_seed = spec.seed if seed is None else _check_seed(seed)
            world = listed.concat(
                _random_world(spec, self.start, self.goal, self.vehicle.body_radius, use_seed,
                              self.source)
            )
        for arr in (world.position, world.velocity, world.radius, world.lower, world.upper):
            arr.setflags(write=False)
        return world


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def _random_world(
    spec: RandomObstacles,
    start: np.ndarray,
    goal: np.ndarray,
    body_radius: float,
    seed: int,
    source: str = "<memory>",
) -> World:
    """Vectorised rejection sampling of the random obstacles (see Mission.world)."""
    rng = np.random.default_rng(seed)
    lo = spec.lower + spec.radius
    hi = spec.upper - spec.radius
    keep_out = spec.radius + body_radius + RANDOM_CLEARANCE
    n = spec.count
    centres = np.empty((0, 3))
    for _ in range(200):  # rounds, each a batch of candidates; load checked there is room
        need = n - len(centres)
        if need <= 0:
            break
        cand = rng.uniform(lo, hi, size=(64 + 100 * need, 3))
        ok = (np.linalg.norm(cand - start, axis=1) > keep_out) & (
            np.linalg.norm(cand - goal, axis=1) > keep_out
        )
        centres = np.vstack([centres, cand[ok][:need]])
    if len(centres) < n:
        raise MissionError(
            source, "random_obstacles.bounds",
            f"could not place {n} obstacles away from the start and goal (seed {seed})",
        )
    directions = rng.standard_normal((n, 3))
    norms = np.linalg.norm(directions, axis=1, keepdims=True)
    directions = np.where(norms > 1e-12, directions / np.maximum(norms, 1e-12), [1.0, 0.0, 0.0])
    speeds = rng.uniform(spec.speed_min, spec.speed_max, size=(n, 1))
    return World(
        tuple(f"rnd-{i}" for i in range(n)),
        centres,
        directions * speeds,
        np.full(n, float(spec.radius)),
        np.tile(lo, (n, 1)),
        np.tile(hi, (n, 1)),
    )
