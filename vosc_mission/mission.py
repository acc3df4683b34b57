"""Mission YAML -> validated frozen objects. The one mission parser.

`load_mission(path)` reads a file, `parse_mission(text)` a string; both validate
everything and raise MissionError, whose str() is one line naming the file, the field
(dotted path such as `obstacles[1].radius`) and the offending value. Arrays in the
returned objects are read-only numpy arrays, units m, m/s, m/s^2, frame local ENU.
`dump_mission(mission)` writes YAML text that loads back to an equal mission.
Format and limits: docs/missions.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import math
import os
import re
import stat
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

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


# ---------------------------------------------------------------- YAML reading


class _Refused(Exception):
    def __init__(self, message: str, mark: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


class _NoDuplicateKeys:
    """Constructor mix-in: refuse merge keys and duplicate keys in a mapping."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen: set[tuple[str, str]] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _Refused("YAML merge keys (<<) are not allowed", key_node.start_mark)
            if isinstance(key_node, yaml.ScalarNode):
                k = (key_node.tag, key_node.value)
                if k in seen:
                    raise _Refused(f"duplicate key {key_node.value!r}", key_node.start_mark)
                seen.add(k)
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]


class _StrictLoader(_NoDuplicateKeys, yaml.SafeLoader):
    """Pure-Python SafeLoader refusing anchors, aliases, merge/duplicate keys, deep nesting."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        _check_event(event, self._depth + 1)
        self._nodes += 1
        if self._nodes > MAX_EVENTS:
            raise _Refused(f"too many YAML nodes (> {MAX_EVENTS})", event.start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_CSafeLoader = getattr(yaml, "CSafeLoader", None)  # libyaml: ~20x faster on big hostile files

if _CSafeLoader is not None:

    class _CStrictLoader(_NoDuplicateKeys, _CSafeLoader):  # type: ignore[valid-type,misc]
        """libyaml SafeLoader with the duplicate/merge key checks (events pre-scanned)."""


def _check_event(event: Any, depth: int) -> None:
    if isinstance(event, yaml.AliasEvent):
        raise _Refused(f"YAML aliases are not allowed (*{event.anchor})", event.start_mark)
    if getattr(event, "anchor", None) is not None:
        raise _Refused(f"YAML anchors are not allowed (&{event.anchor})", event.start_mark)
    if depth > MAX_DEPTH:
        raise _Refused(f"nesting deeper than {MAX_DEPTH} levels", event.start_mark)


def _scan_events(text: str) -> None:
    """Refuse anchors, aliases and deep nesting from the libyaml event stream."""
    parser = _CSafeLoader(text)  # type: ignore[misc]
    depth = 0
    count = 0
    try:
        while parser.check_event():
            event = parser.get_event()
            count += 1
            if count > MAX_EVENTS:
                raise _Refused(f"too many YAML nodes (> {MAX_EVENTS})", event.start_mark)
            if isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                depth -= 1
                continue
            _check_event(event, depth + 1)
            if isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                depth += 1
    finally:
        parser.dispose()


def _where(mark: Any) -> str:
    if mark is None:
        return "<yaml>"
    return f"line {mark.line + 1} column {mark.column + 1}"


def _read_yaml(text: str, source: str) -> Any:
    loader = None
    try:
        if _CSafeLoader is not None:
            _scan_events(text)
            loader = _CStrictLoader(text)
        else:  # pragma: no cover - PyYAML without libyaml
            loader = _StrictLoader(text)
        return loader.get_single_data()
    except _Refused as e:
        raise MissionError(source, _where(e.mark), e.message) from None
    except yaml.reader.ReaderError as e:
        raise MissionError(source, "<yaml>", f"YAML error: unacceptable character "
                           f"#x{e.character:04x} at position {e.position}: {e.reason}") from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        parts = [str(x) for x in (e.context, e.problem) if x] or ["unparseable"]
        problem = " ".join(", ".join(parts).split())
        raise MissionError(source, _where(mark), f"YAML error: {problem}") from None
    except yaml.YAMLError as e:
        raise MissionError(source, "<yaml>", f"YAML error: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise MissionError(source, "<yaml>", "nesting too deep") from None
    finally:
        if loader is not None:
            loader.dispose()


def _decode(raw: bytes, source: str) -> str:
    if b"\x00" in raw:
        raise MissionError(source, "<file>", "binary file (contains NUL bytes), not YAML text")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise MissionError(
            source, "<file>",
            f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})",
        ) from None


def _near_misses(path: Path) -> str:
    """'; did you mean A?' naming the mission file whose name is closest to path's, from its
    directory, ./missions and ./missions/cases; '' when none is close."""
    found: dict[str, Path] = {}
    for folder in (path.parent, Path("missions"), Path("missions") / "cases"):
        with contextlib.suppress(OSError):
            for f in sorted(folder.iterdir()):
                if f.suffix in (".yaml", ".yml") and f.is_file():
                    found.setdefault(f.name, f)
    names = difflib.get_close_matches(path.name, list(found), n=1, cutoff=0.6)
    if not names:
        return ""
    return "; did you mean " + " or ".join(str(found[n]) for n in names) + "?"


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file. Raises MissionError (never another error)."""
    source = str(path)
    p = Path(path)
    try:
        st = os.stat(p)
        if stat.S_ISDIR(st.st_mode):
            raise MissionError(source, "<file>", "is a directory, not a mission file")
        if not stat.S_ISREG(st.st_mode):
            raise MissionError(source, "<file>", "not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise MissionError(
                source, "<file>", f"file too large ({st.st_size} bytes > {MAX_FILE_BYTES})"
            )
        with open(p, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except MissionError:
        raise
    except FileNotFoundError:
        raise MissionError(source, "<file>", "no such file" + _near_misses(p)) from None
    except PermissionError:
        raise MissionError(source, "<file>", "permission denied") from None
    except IsADirectoryError:
        raise MissionError(source, "<file>", "is a directory, not a mission file") from None
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        raise MissionError(source, "<file>", f"cannot read ({reason})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise MissionError(source, "<file>", f"file too large (> {MAX_FILE_BYTES} bytes)")
    return parse_mission(raw, source)


def parse_mission(text: str | bytes, source: str = "<string>") -> Mission:
    """Validate mission YAML given as text (or bytes). Raises MissionError."""
    if isinstance(text, bytes):
        if len(text) > MAX_FILE_BYTES:
            raise MissionError(source, "<file>", f"too large (> {MAX_FILE_BYTES} bytes)")
        text = _decode(text, source)
    if len(text) > MAX_FILE_BYTES:
        raise MissionError(source, "<file>", f"too large (> {MAX_FILE_BYTES} characters)")
    if "\x00" in text:
        raise MissionError(source, "<file>", "binary data (contains NUL characters), not YAML")
    data = _read_yaml(text, source)
    if data is None:
        raise MissionError(source, "<document>", "empty file: no mission in it")
    return mission_from_dict(data, source)


# ---------------------------------------------------------------- validation


def _show(value: Any) -> str:
    """Short one-line repr of an offending value."""
    try:
        r = repr(value)
    except Exception:  # noqa: BLE001 - a repr must never mask the real error
        r = f"<{type(value).__name__}>"
    return r if len(r) <= 60 else r[:57] + "..."


def _kind(value: Any) -> str:
    return {
        "NoneType": "null", "str": "string", "bool": "boolean", "dict": "mapping",
        "list": "list", "int": "integer", "float": "number",
    }.get(type(value).__name__, type(value).__name__)


class _V:
    """Validator bound to one source; every check raises MissionError(source, path, ...)."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, message: str) -> MissionError:
        return MissionError(self.source, path, message)

    def mapping(
        self, value: Any, path: str, required: tuple[str, ...], optional: tuple[str, ...] = ()
    ) -> dict[str, Any]:
        where = path or "<document>"
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a mapping, got {_kind(value)} {_show(value)}")
        allowed = required + optional
        for key in value:
            if not isinstance(key, str):
                raise self.fail(where, f"keys must be strings, got {_kind(key)} key {_show(key)}")
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
                hint = f" (did you mean {close[0]!r}?)" if close else (
                    f" (allowed: {', '.join(allowed)})"
                )
                shown = key if len(key) <= 40 else key[:37] + "..."
                raise self.fail(_join(path, shown), f"unknown key {_show(key)}{hint}")
        for key in required:
            if key not in value:
                raise self.fail(_join(path, key), "missing required field")
        return value

    def number(
        self, value: Any, path: str, unit: str = "", *, gt: float | None = None,
        ge: float | None = None, le: float | None = None, lt: float | None = None,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(path, f"must be a number, got {_kind(value)} {_show(value)}")
        try:
            x = float(value)
        except OverflowError:
            raise self.fail(path, f"absurdly large number {_show(value)}") from None
        if not math.isfinite(x):
            raise self.fail(path, f"must be a finite number, got {_show(value)}")
        u = f" {unit}" if unit else ""
        if gt is not None and not x > gt:
            raise self.fail(path, f"must be > {gt:g}{u}, got {_show(value)}")
        if ge is not None and not x >= ge:
            raise self.fail(path, f"must be >= {ge:g}{u}, got {_show(value)}")
        if lt is not None and not x < lt:
            raise self.fail(path, f"must be < {lt:g}{u}, got {_show(value)}")
        if le is not None and not x <= le:
            raise self.fail(path, f"must be <= {le:g}{u} (absurd), got {_show(value)}")
        return x

    def integer(self, value: Any, path: str, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(path, f"must be an integer, got {_kind(value)} {_show(value)}")
        if not lo <= value <= hi:
            raise self.fail(path, f"must be an integer in [{lo}, {hi}], got {_show(value)}")
        return int(value)

    def string(self, value: Any, path: str, pattern: re.Pattern[str], what: str) -> str:
        if not isinstance(value, str):
            raise self.fail(path, f"must be a string, got {_kind(value)} {_show(value)}")
        if not pattern.match(value):
            raise self.fail(path, f"{what}, got {_show(value)}")
        return value

    def vector(self, value: Any, path: str, bound: float, unit: str, n: int = 3) -> np.ndarray:
        if not isinstance(value, (list, tuple)):
            raise self.fail(path, f"must be a list of {n} numbers, got {_kind(value)} {_show(value)}")
        if len(value) != n:
            raise self.fail(path, f"must have {n} coordinates [x, y, z], got {len(value)}: {_show(value)}")
        out = [self.number(c, f"{path}[{i}]", unit) for i, c in enumerate(value)]
        arr = np.array(out, float)
        if float(np.max(np.abs(arr))) > bound:
            raise self.fail(path, f"magnitude beyond {bound:g} {unit} (absurd): {_show(value)}")
        return arr

    def listing(self, value: Any, path: str, max_len: int) -> list[Any]:
        if not isinstance(value, list):
            raise self.fail(path, f"must be a list, got {_kind(value)} {_show(value)}")
        if len(value) > max_len:
            raise self.fail(path, f"too many entries ({len(value)} > {max_len})")
        return value


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


_TOP_REQUIRED = ("name", "frame", "vehicle", "route")
_TOP_OPTIONAL = ("obstacles", "random_obstacles", "planner", "perception", "geofence", "yaw",
                 "home")
_VEHICLE = ("max_speed", "max_accel", "body_radius", "sensing_range")
_PERCEPTION = tuple(f.name for f in dataclasses.fields(Perception))


def mission_from_dict(data: Any, source: str = "<memory>") -> Mission:
    """Validate an already-parsed YAML document (plain dicts/lists). Raises MissionError."""
    v = _V(source)
    if not isinstance(data, dict):
        raise v.fail("<document>", f"top level must be a mapping of mission fields, got {_kind(data)} {_show(data)}")
    d = v.mapping(data, "", _TOP_REQUIRED, _TOP_OPTIONAL)

    name = v.string(d["name"], "name", _NAME_RE,
                    "must be 1-80 letters, digits, spaces, '_', '.' or '-', starting alphanumeric")
    frame = d["frame"]
    if not isinstance(frame, str) or frame not in FRAMES:
        raise v.fail("frame", f"must be one of {', '.join(FRAMES)}, got {_show(frame)}")
    home = None
    if frame == "geodetic" or d.get("home") is not None:
        from vosc_mission.geodetic import document_to_local, parse_home

        home = parse_home(v, d.get("home"), required=frame == "geodetic")
        if frame == "geodetic":  # converted once, here; validated below like any mission
            d, frame = document_to_local(v, d, home), "local_enu"

    vehicle = _vehicle(v, d["vehicle"])
    route, specs = _route(v, d["route"])
    planner = _planner(v, d.get("planner"), vehicle)
    waypoints = _waypoint_specs(v, specs, vehicle, planner)
    obstacles = _obstacles(v, d.get("obstacles"))
    perception = _perception(v, d.get("perception"))
    geofence = _geofence(v, d.get("geofence"))
    yaw = _yaw(v, d.get("yaw", "travel"))
    random_obstacles = _random(v, d.get("random_obstacles"), route, vehicle)

    _check_route_clear(v, route, obstacles, vehicle, planner)
    if geofence is not None:
        lower, upper = geofence
        outside = np.any((route < lower) | (route > upper), axis=1)
        if outside.any():
            k = int(np.argmax(outside))
            raise v.fail(f"route[{k}]", f"waypoint {_show(route[k].tolist())} is outside the geofence")

    return Mission(
        name=name,
        frame=frame,
        vehicle=vehicle,
        route=route,
        waypoints=waypoints,
        obstacles=obstacles,
        random_obstacles=random_obstacles,
        planner=planner,
        perception=perception,
        geofence=geofence,
        yaw=yaw,
        home=home,
        source=source,
    )


def _vehicle(v: _V, value: Any) -> VehicleLimits:
    d = v.mapping(value, "vehicle", _VEHICLE)
    return VehicleLimits(
        max_speed=v.number(d["max_speed"], "vehicle.max_speed", "m/s", gt=0, le=MAX_SPEED),
        max_accel=v.number(d["max_accel"], "vehicle.max_accel", "m/s^2", gt=0, le=MAX_ACCEL),
        body_radius=v.number(d["body_radius"], "vehicle.body_radius", "m", ge=0, le=MAX_BODY_RADIUS),
        sensing_range=v.number(d["sensing_range"], "vehicle.sensing_range", "m", gt=0, le=MAX_RANGE),
    )


_WAYPOINT_REQUIRED = ("position",)
_WAYPOINT_OPTIONAL = ("hold_s", "speed", "acceptance_radius")


def _route(v: _V, value: Any) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """(route (M, 3) m, the attribute mapping of each waypoint ({} for [x, y, z]))."""
    pts = v.listing(value, "route", MAX_WAYPOINTS)
    if len(pts) < 2:
        raise v.fail("route", f"needs at least 2 waypoints (start and goal), got {len(pts)}")
    specs: list[dict[str, Any]] = []
    coords = []
    for i, item in enumerate(pts):
        path = f"route[{i}]"
        if isinstance(item, dict):
            d = v.mapping(item, path, _WAYPOINT_REQUIRED, _WAYPOINT_OPTIONAL)
            coords.append(v.vector(d["position"], path + ".position", MAX_COORD, "m"))
            specs.append(d)
        else:
            coords.append(v.vector(item, path, MAX_COORD, "m"))
            specs.append({})
    pts = [s.get("position", p) for s, p in zip(specs, pts, strict=True)]
    route = np.array(coords)
    legs = np.linalg.norm(np.diff(route, axis=0), axis=1)
    if (legs < MIN_LEG).any():
        k = int(np.argmax(legs < MIN_LEG)) + 1
        raise v.fail(f"route[{k}]", f"waypoint {_show(pts[k])} coincides with route[{k - 1}] "
                     f"(closer than {MIN_LEG} m)")
    return _frozen(route), specs


def _waypoint_specs(v: _V, specs: list[dict[str, Any]], vehicle: VehicleLimits,
                    planner: PlannerParams) -> tuple[WaypointSpec, ...]:
    """The waypoints' attributes, validated; () when every waypoint is a plain [x, y, z]."""
    if not any(specs):
        return ()
    cruise = min(planner.cruise_speed or vehicle.max_speed, vehicle.max_speed)
    out = []
    for i, d in enumerate(specs):
        path = f"route[{i}]."
        hold = v.number(d.get("hold_s", 0.0), path + "hold_s", "s", ge=0, le=MAX_HOLD_S)
        speed = d.get("speed")
        if speed is not None:
            speed = v.number(speed, path + "speed", "m/s", gt=0, le=MAX_SPEED)
            if speed > cruise:
                raise v.fail(path + "speed", f"must be <= the cruise speed ({cruise:g} m/s: "
                             f"planner.cruise_speed, else vehicle.max_speed), got {_show(speed)}")
            if i == len(specs) - 1:
                raise v.fail(path + "speed", "the goal starts no leg: a speed there means "
                             f"nothing, got {_show(speed)}")
        radius = d.get("acceptance_radius")
        if radius is not None:
            radius = v.number(radius, path + "acceptance_radius", "m", gt=0, le=MAX_ACCEPTANCE)
        if hold > 0 and i == len(specs) - 1:
            raise v.fail(path + "hold_s", "the goal ends the mission: hold at an earlier "
                         f"waypoint, got {_show(d['hold_s'])}")
        out.append(WaypointSpec(hold_s=hold, speed=speed, acceptance_radius=radius))
    return () if all(w == WaypointSpec() for w in out) else tuple(out)


def _record(v: _V, cls: type, value: Any, path: str) -> Any:
    """A tuning record (core.tuning) from a mapping, built from its fields: every key must
    be a field, each value within the range in the field's metadata, a nested record from
    a nested mapping. Omitted fields keep their defaults."""
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    d = v.mapping(value, path, (), tuple(f.name for f in fields))
    out: dict[str, Any] = {}
    for f in fields:
        if f.name not in d:
            continue
        x, where, t = d[f.name], _join(path, f.name), hints[f.name]
        meta = f.metadata
        if dataclasses.is_dataclass(t):
            out[f.name] = _record(v, t, x, where)
        elif t is bool:
            if not isinstance(x, bool):
                raise v.fail(where, f"must be true or false, got {_kind(x)} {_show(x)}")
            out[f.name] = x
        elif t is int:
            b = meta.get("bounds", {})
            out[f.name] = v.integer(x, where, int(b.get("ge", 0)), int(b.get("le", 2**31)))
        elif x is None and f.default is None:
            out[f.name] = None
        else:
            out[f.name] = v.number(x, where, meta.get("unit", ""), **meta.get("bounds", {}))
    return cls(**out)


def _planner(v: _V, value: Any, vehicle: VehicleLimits) -> PlannerParams:
    if value is None:
        return PlannerParams()
    params = _record(v, PlannerParams, value, "planner")
    cruise = params.cruise_speed
    if cruise is not None and cruise > vehicle.max_speed:
        raise v.fail("planner.cruise_speed",
                     f"must be <= vehicle.max_speed ({vehicle.max_speed:g} m/s), got {_show(cruise)}")
    return params


def _obstacles(v: _V, value: Any) -> tuple[ObstacleSpec, ...]:
    if value is None:
        return ()
    items = v.listing(value, "obstacles", MAX_OBSTACLES)
    out: list[ObstacleSpec] = []
    seen: dict[str, int] = {}
    for i, item in enumerate(items):
        path = f"obstacles[{i}]"
        d = v.mapping(item, path, ("id", "position", "radius"), ("velocity",))
        oid = d["id"]
        if isinstance(oid, int) and not isinstance(oid, bool):
            oid = str(oid)
        oid = v.string(oid, path + ".id", _ID_RE,
                       "must be 1-64 letters, digits, '_', '.', ':' or '-', starting alphanumeric")
        if oid.startswith("rnd-"):
            raise v.fail(path + ".id", f"ids starting with 'rnd-' are reserved for random obstacles, got {oid!r}")
        if oid in seen:
            raise v.fail(path + ".id", f"duplicate id {oid!r} (also obstacles[{seen[oid]}])")
        seen[oid] = i
        position = v.vector(d["position"], path + ".position", MAX_COORD, "m")
        velocity = d.get("velocity")
        vel = np.zeros(3) if velocity is None else v.vector(velocity, path + ".velocity", MAX_SPEED, "m/s")
        if float(np.linalg.norm(vel)) > MAX_SPEED:
            raise v.fail(path + ".velocity", f"speed beyond {MAX_SPEED:g} m/s (absurd): {_show(velocity)}")
        radius = v.number(d["radius"], path + ".radius", "m", gt=0, le=MAX_RADIUS)
        out.append(ObstacleSpec(oid, _frozen(position), _frozen(vel), radius))
    return tuple(out)


def _perception(v: _V, value: Any) -> Perception:
    if value is None:
        return Perception()
    d = v.mapping(value, "perception", (), _PERCEPTION)
    base = Perception()
    return Perception(
        position_noise=v.number(d.get("position_noise", base.position_noise),
                                "perception.position_noise", "m", ge=0, le=100.0),
        rate=v.number(d.get("rate", base.rate), "perception.rate", "Hz", gt=0, le=1000.0),
    )


def _box(v: _V, value: Any, path: str) -> tuple[np.ndarray, np.ndarray]:
    d = v.mapping(value, path, ("min", "max"))
    lower = v.vector(d["min"], path + ".min", MAX_COORD, "m")
    upper = v.vector(d["max"], path + ".max", MAX_COORD, "m")
    bad = lower >= upper
    if bad.any():
        k = int(np.argmax(bad))
        raise v.fail(path, f"min must be < max on every axis, axis {'xyz'[k]}: "
                     f"min {lower[k]:g} >= max {upper[k]:g}")
    return _frozen(lower), _frozen(upper)


def _geofence(v: _V, value: Any) -> tuple[np.ndarray, np.ndarray] | None:
    return None if value is None else _box(v, value, "geofence")


def _yaw(v: _V, value: Any) -> str | float:
    if isinstance(value, str):
        if value != "travel":
            raise v.fail("yaw", f"must be 'travel' or a heading in degrees, got {_show(value)}")
        return value
    return v.number(value, "yaw", "deg", ge=-360.0, le=360.0)


def _random(v: _V, value: Any, route: np.ndarray, vehicle: VehicleLimits) -> RandomObstacles | None:
    if value is None:
        return None
    p = "random_obstacles"
    d = v.mapping(value, p, ("count", "bounds", "radius", "speed"), ("seed",))
    count = v.integer(d["count"], p + ".count", 0, MAX_OBSTACLES)
    seed = v.integer(d.get("seed", 0), p + ".seed", 0, 2**63 - 1)
    lower, upper = _box(v, d["bounds"], p + ".bounds")
    radius = v.number(d["radius"], p + ".radius", "m", gt=0, le=MAX_RADIUS)
    speed = d["speed"]
    if not isinstance(speed, list) or len(speed) != 2:
        raise v.fail(p + ".speed", f"must be a list [min, max] in m/s, got {_show(speed)}")
    lo = v.number(speed[0], p + ".speed[0]", "m/s", ge=0, le=MAX_SPEED)
    hi = v.number(speed[1], p + ".speed[1]", "m/s", ge=0, le=MAX_SPEED)
    if lo > hi:
        raise v.fail(p + ".speed", f"range reversed: min {lo:g} > max {hi:g} m/s")
    span = upper - lower
    if (span <= 2 * radius).any():
        k = int(np.argmax(span <= 2 * radius))
        raise v.fail(p + ".radius", f"{radius:g} m spheres do not fit in the bounds "
                     f"(axis {'xyz'[k]} spans {span[k]:g} m)")
    spec = RandomObstacles(count, seed, lower, upper, radius, lo, hi)
    if count > 0:
        # Deterministic probe of how much of the box is away from the start and goal, so
        # that Mission.world(seed) succeeds for every seed.
        probe = np.random.default_rng(0).uniform(lower + radius, upper - radius, size=(4096, 3))
        keep_out = radius + vehicle.body_radius + RANDOM_CLEARANCE
        free = (np.linalg.norm(probe - route[0], axis=1) > keep_out) & (
            np.linalg.norm(probe - route[-1], axis=1) > keep_out
        )
        if free.mean() < MIN_FREE_FRACTION:
            raise v.fail(p + ".bounds", "box leaves too little room for obstacles away from "
                         f"the start and goal ({100 * free.mean():.1f} % free)")
    return spec


def _check_route_clear(
    v: _V, route: np.ndarray, obstacles: tuple[ObstacleSpec, ...], vehicle: VehicleLimits,
    planner: PlannerParams,
) -> None:
    """The start is outside every inflated obstacle; no waypoint lies inside a static one."""
    if not obstacles:
        return
    pos = np.array([o.position for o in obstacles])
    rad = np.array([o.radius for o in obstacles])
    static = np.array([o.static for o in obstacles])
    inflated = rad + vehicle.body_radius + planner.margin
    dist0 = np.linalg.norm(pos - route[0], axis=1)
    inside = dist0 <= inflated
    if inside.any():
        i = int(np.argmax(inside))
        raise v.fail(f"obstacles[{i}].position",
                     f"start {_show(route[0].tolist())} is inside obstacle {obstacles[i].id!r} "
                     f"(distance {dist0[i]:.3g} m <= radius + body + margin {inflated[i]:.3g} m)")
    if static.any():
        spos, reach = pos[static], rad[static] + vehicle.body_radius
        block = max(1, (1 << 18) // len(spos))  # waypoints per chunk: bounded memory
        for k0 in range(0, len(route), block):
            d = np.linalg.norm(route[k0:k0 + block, None, :] - spos[None, :, :], axis=2)
            hit = d <= reach[None, :]  # (chunk, S)
            if hit.any():
                dk, j = np.unravel_index(int(np.argmax(hit)), hit.shape)
                k, i = k0 + int(dk), int(np.flatnonzero(static)[j])
                raise v.fail(f"route[{k}]", f"waypoint {_show(route[k].tolist())} is inside "
                             f"static obstacle {obstacles[i].id!r} (obstacles[{i}])")


# ---------------------------------------------------------------- writing


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a).ravel()]


def _waypoint_dict(position: np.ndarray, spec: WaypointSpec | None) -> Any:
    """[x, y, z], or {position, ...} with the attributes that differ from the defaults."""
    if spec is None or spec == WaypointSpec():
        return _floats(position)
    out: dict[str, Any] = {"position": _floats(position)}
    if spec.hold_s:
        out["hold_s"] = float(spec.hold_s)
    if spec.speed is not None:
        out["speed"] = float(spec.speed)
    if spec.acceptance_radius is not None:
        out["acceptance_radius"] = float(spec.acceptance_radius)
    return out


def _record_dict(record: Any, top: bool) -> dict[str, Any]:
    """A tuning record as plain data: the top-level fields that are set, and of the
    nested records only what differs from their defaults (a default mission's dump stays
    short)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(record):
        x = getattr(record, f.name)
        if dataclasses.is_dataclass(x):
            sub = _record_dict(x, False)
            if sub:
                out[f.name] = sub
        elif x is not None and (top or x != f.default):
            out[f.name] = x if isinstance(x, (bool, int)) else float(x)
    return out


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    """Plain-data form of a mission (what dump_mission writes)."""
    veh = mission.vehicle
    out: dict[str, Any] = {
        "name": mission.name,
        "frame": mission.frame,
        "vehicle": {
            "max_speed": float(veh.max_speed),
            "max_accel": float(veh.max_accel),
            "body_radius": float(veh.body_radius),
            "sensing_range": float(veh.sensing_range),
        },
        "route": [_waypoint_dict(p, w) for p, w in
                  zip(mission.route, mission.waypoints or [None] * len(mission.route),
                      strict=True)],
        "obstacles": [
            {"id": o.id, "position": _floats(o.position), "velocity": _floats(o.velocity),
             "radius": float(o.radius)}
            for o in mission.obstacles
        ],
    }
    r = mission.random_obstacles
    if r is not None:
        out["random_obstacles"] = {
            "count": int(r.count), "seed": int(r.seed),
            "bounds": {"min": _floats(r.lower), "max": _floats(r.upper)},
            "radius": float(r.radius), "speed": [float(r.speed_min), float(r.speed_max)],
        }
    out["planner"] = _record_dict(mission.planner, True)
    out["perception"] = {
        "position_noise": float(mission.perception.position_noise),
        "rate": float(mission.perception.rate),
    }
    if mission.geofence is not None:
        out["geofence"] = {"min": _floats(mission.geofence[0]), "max": _floats(mission.geofence[1])}
    out["yaw"] = mission.yaw if isinstance(mission.yaw, str) else float(mission.yaw)
    if mission.home is not None:
        out["home"] = _floats(mission.home)
    return out


def dump_mission(mission: Mission) -> str:
    """YAML text that load_mission reads back to an equal mission.

    Random obstacles are written as the generator plus its seed (not expanded): the
    loader regenerates exactly the same obstacles, so `Mission.world()` of the loaded copy
    equals the original's. To record a run with another seed, dump `mission.with_seed(s)`.
    """
    header = (
        f"# Mission {mission.name!s}, written by vosc (dump_mission) from {_one_line(mission.source)}.\n"
        "# Random obstacles are stored as generator + seed; Mission.world() regenerates them.\n"
    )
    return header + yaml.safe_dump(
        mission_to_dict(mission), sort_keys=False, default_flow_style=None, width=100
    )


def describe_mission(mission: Mission) -> str:
    """One line: '<name>, <M> waypoints, <N> obstacles (<listed> listed[, <n> random seed s])'."""
    parts = [f"{len(mission.obstacles)} listed"]
    r = mission.random_obstacles
    if r is not None:
        parts.append(f"{r.count} random, seed {r.seed}")
    return (
        f"{mission.name}, {len(mission.route)} waypoints, {mission.obstacle_count} "
        f"obstacle{'' if mission.obstacle_count == 1 else 's'} "
        f"({', '.join(parts)})"
    )
