"""Validation of a parsed mission document (plain dicts and lists) into a Mission: every
field checked, one-line MissionError naming the file, the field and the value. The
planner section is built from PlannerParams' fields (core.tuning metadata)."""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import typing
from typing import Any

import numpy as np

from vosc_mission.core.route import WaypointSpec
from vosc_mission.core.types import PlannerParams, VehicleLimits
from vosc_mission.mission_model import (
    _ID_RE,
    _NAME_RE,
    FRAMES,
    MAX_ACCEL,
    MAX_ACCEPTANCE,
    MAX_BODY_RADIUS,
    MAX_COORD,
    MAX_HOLD_S,
    MAX_OBSTACLES,
    MAX_RADIUS,
    MAX_RANGE,
    MAX_SPEED,
    MAX_WAYPOINTS,
    MIN_FREE_FRACTION,
    MIN_LEG,
    RANDOM_CLEARANCE,
    Mission,
    MissionError,
    ObstacleSpec,
    Perception,
    RandomObstacles,
    _frozen,
)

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
