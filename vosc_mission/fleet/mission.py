"""Fleet mission YAML -> validated frozen objects.

A fleet mission has `vehicles:` (each an `id`, a `vehicle` and a `route`, optionally its
own `planner`) instead of the single `vehicle` + `route`; everything else (`obstacles`,
`random_obstacles`, `planner`, `perception`, `geofence`, `yaw`, `frame`, `home`) is shared,
plus an optional `reciprocity: {share: S}`. Every vehicle's part is validated by the one
mission parser (`vosc_mission.mission.mission_from_dict`) as the single-vehicle mission it
flies; the fleet adds unique ids, starts and goals that do not overlap, and the limits
below. Errors are MissionError, one line: file, field (`vehicles[1].route[0]`), value.
Units m, m/s, frame local ENU (one shared origin). Format: docs/fleet.md.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vosc_mission.core.world import World
from vosc_mission.fleet.reciprocity import SHARE
from vosc_mission.mission import (
    MAX_FILE_BYTES,
    RANDOM_CLEARANCE,
    Mission,
    MissionError,
    describe_mission,
    load_mission,
    mission_from_dict,
)

MAX_VEHICLES = 64  # vehicles in one fleet mission

MIN_SHARE = 0.05  # below this a vehicle would leave nearly all avoidance to its peers
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$")  # also a directory name
_VEHICLE_REQUIRED = ("id", "vehicle", "route")
_VEHICLE_OPTIONAL = ("planner",)
_SHARED = ("name", "frame", "obstacles", "random_obstacles", "planner", "perception",
           "geofence", "yaw", "home")
_TOP = ("vehicles", "reciprocity", *_SHARED)
# fields of a vehicle's own mission whose errors come from its route meeting a shared
# section: the message then says which vehicle
_INTERPLAY = ("random_obstacles.bounds", "planner.cruise_speed")


@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle of a fleet: its id and the single-vehicle mission it flies (its limits,
    route and planner settings with the fleet's shared obstacles and perception)."""

    id: str
    mission: Mission


@dataclass(frozen=True)
class FleetMission:
    name: str
    vehicles: tuple[FleetVehicle, ...]
    share: float = SHARE  # each vehicle's share of the avoidance of a peer, (0, 1]
    source: str = "<memory>"

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles)

    @property
    def body_radius(self) -> np.ndarray:
        """(N,) m, every vehicle's body radius."""
        return np.array([v.mission.vehicle.body_radius for v in self.vehicles], float)

    def world(self, seed: int | None = None) -> World:
        """The obstacles' true motion (shared by every vehicle); `seed` overrides
        random_obstacles.seed. Random obstacles are drawn as for the first vehicle's
        mission (away from its start and goal); those that would start within radius +
        body radius + RANDOM_CLEARANCE of another vehicle's start or goal are left out."""
        world = self.vehicles[0].mission.world(seed)
        rnd = np.array([i.startswith("rnd-") for i in world.ids], bool)
        if not rnd.any() or len(self.vehicles) == 1:
            return world
        ends = np.array([p for v in self.vehicles[1:] for p in (v.mission.start, v.mission.goal)])
        reach = np.array([v.mission.vehicle.body_radius for v in self.vehicles[1:]
                          for _ in range(2)])
        dist = np.linalg.norm(world.position[:, None, :] - ends[None], axis=2)
        near = (dist <= world.radius[:, None] + reach[None] + RANDOM_CLEARANCE).any(axis=1)
        keep = ~(rnd & near)
        if keep.all():
            return world
        return World(tuple(i for i, k in zip(world.ids, keep, strict=True) if k),
                     world.position[keep], world.velocity[keep], world.radius[keep],
                     world.lower[keep], world.upper[keep])


def _show(value: Any) -> str:
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


def _points(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:g}" for x in a) + "]"


def _vehicle_doc(shared: dict[str, Any], entry: dict[str, Any]) -> dict[str, Any]:
    """The single-vehicle mission document of one fleet vehicle."""
    doc = {k: v for k, v in shared.items() if k in _SHARED}
    doc["vehicle"] = entry["vehicle"]
    doc["route"] = entry["route"]
    if "planner" in entry:
        doc["planner"] = entry["planner"]
    return doc


def _vehicle_mission(source: str, i: int, vid: str, doc: dict[str, Any],
                     own_planner: bool) -> Mission:
    """mission_from_dict of one vehicle's document, its errors named as fleet fields."""
    try:
        return mission_from_dict(doc, source)
    except MissionError as err:
        fld, msg = err.field, err.message
        if fld.startswith(("vehicle", "route")) or (own_planner and fld.startswith("planner")):
            fld = f"vehicles[{i}].{fld}"
        elif fld in _INTERPLAY or (fld.startswith("obstacles[") and fld.endswith(".position")):
            msg = f"{msg} (vehicles[{i}], id {vid!r})"
        raise MissionError(source, fld, msg) from None


def _mapping(source: str, value: Any, path: str, required: tuple[str, ...],
             optional: tuple[str, ...] = ()) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise MissionError(source, path or "<document>", "must be a mapping, got "
                           f"{type(value).__name__} {_show(value)}")
    allowed = required + optional
    for key in value:
        if key not in allowed:
            raise MissionError(source, f"{path}.{key}" if path else str(key),
                               f"unknown key {_show(key)} (allowed: {', '.join(allowed)})")
    for key in required:
        if key not in value:
            raise MissionError(source, f"{path}.{key}" if path else key, "missing required field")
    return value


def _share(source: str, value: Any) -> float:
    if value is None:
        return SHARE
    d = _mapping(source, value, "reciprocity", (), ("share",))
    share = d.get("share", SHARE)
    if isinstance(share, bool) or not isinstance(share, (int, float)) or not (
            MIN_SHARE <= float(share) <= 1.0):
        raise MissionError(source, "reciprocity.share",
                           f"must be a number in [{MIN_SHARE:g}, 1], got {_show(share)}")
    return float(share)


def _check_apart(source: str, fleet: list[FleetVehicle], end: int) -> None:
    """No two starts (end 0) or goals (end -1) closer than the sum of the body radii."""
    pts = np.array([v.mission.route[end] for v in fleet])
    rad = np.array([v.mission.vehicle.body_radius for v in fleet])
    dist = np.linalg.norm(pts[:, None, :] - pts[None], axis=2)
    reach = rad[:, None] + rad[None]
    bad = np.triu(dist <= reach, k=1)
    if not bad.any():
        return
    i, j = (int(x) for x in np.argwhere(bad)[0])
    what = "start" if end == 0 else "goal"
    k = 0 if end == 0 else len(fleet[j].mission.route) - 1
    raise MissionError(
        source, f"vehicles[{j}].route[{k}]",
        f"{what} {_points(pts[j])} overlaps the {what} of vehicles[{i}] {fleet[i].id!r} "
        f"(centres {dist[i, j]:.3g} m apart <= both body radii {reach[i, j]:.3g} m)")


def fleet_from_dict(data: Any, source: str = "<memory>") -> FleetMission:
    """Validate an already-parsed fleet document (plain dicts/lists). Raises MissionError."""
    d = _mapping(source, data, "", ("name", "frame", "vehicles"), _TOP[1:])
    items = d["vehicles"]
    if not isinstance(items, list) or not items:
        raise MissionError(source, "vehicles", f"must be a non-empty list of vehicles, got "
                           f"{_show(items)}")
    if len(items) > MAX_VEHICLES:
        raise MissionError(source, "vehicles", f"too many vehicles ({len(items)} > {MAX_VEHICLES})")
    share = _share(source, d.get("reciprocity"))
    obstacle_ids = {str(o.get("id")) for o in (d.get("obstacles") or [])
                    if isinstance(o, dict)}
    fleet: list[FleetVehicle] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(items):
        path = f"vehicles[{i}]"
        e = _mapping(source, entry, path, _VEHICLE_REQUIRED, _VEHICLE_OPTIONAL)
        vid = e["id"]
        if isinstance(vid, int) and not isinstance(vid, bool):
            vid = str(vid)
        if not isinstance(vid, str) or not _ID_RE.match(vid):
            raise MissionError(source, path + ".id", "must be 1-32 letters, digits, '_' or '-', "
                               f"starting alphanumeric, got {_show(vid)}")
        if vid in seen:
            raise MissionError(source, path + ".id",
                               f"duplicate id {vid!r} (also vehicles[{seen[vid]}])")
        if vid in obstacle_ids or vid.startswith("rnd-"):
            raise MissionError(source, path + ".id", f"id {vid!r} is also an obstacle's id: "
                               "vehicles and obstacles share one id space")
        seen[vid] = i
        mission = _vehicle_mission(source, i, vid, _vehicle_doc(d, e), "planner" in e)
        fleet.append(FleetVehicle(vid, dataclasses.replace(mission, name=f"{mission.name}.{vid}")))
    _check_apart(source, fleet, 0)
    _check_apart(source, fleet, -1)
    return FleetMission(str(d["name"]), tuple(fleet), share, source)


def _is_yaml_level(err: MissionError) -> bool:
    """The error is about the file or its YAML (not about a mission's fields)."""
    return err.field in ("<file>", "<yaml>") or err.field.startswith("line ")


def _read(path: str | Path) -> Mission | dict[str, Any]:
    """The single-vehicle mission in `path`, or the fleet document (plain data) when it
    fails only as a single-vehicle mission and has a top-level `vehicles`.

    The file is read and its YAML checked by `load_mission` (size, encoding, no anchors,
    aliases, duplicate keys or deep nesting) before it is parsed again here, so the fleet
    document meets the same strict reader. Raises MissionError.
    """
    try:
        return load_mission(path)
    except MissionError as err:
        if _is_yaml_level(err):
            raise
        single = err
    data = yaml.safe_load(Path(path).read_bytes().decode("utf-8-sig"))
    if not (isinstance(data, dict) and "vehicles" in data):
        raise single
    return data


def load_any(path: str | Path) -> Mission | FleetMission:
    """A single-vehicle mission, or a fleet mission when the document has `vehicles:`
    (validated as a fleet). Raises MissionError."""
    data = _read(path)
    return data if isinstance(data, Mission) else fleet_from_dict(data, str(path))


def load_fleet(path: str | Path) -> FleetMission:
    """A fleet mission file (MissionError if it is not one, or not valid)."""
    loaded = load_any(path)
    if isinstance(loaded, Mission):
        raise MissionError(str(path), "vehicles", "missing: a single-vehicle mission, not a fleet")
    return loaded


def is_fleet_file(path: str | Path) -> bool:
    """True when `path` holds a fleet document (valid or not: a top-level `vehicles:` in
    YAML the strict reader accepts); anything else, bad files included, is left to the
    single-vehicle commands to report. Files without the word 'vehicles' are not parsed."""
    try:
        with open(path, "rb") as fh:
            if b"vehicles" not in fh.read(MAX_FILE_BYTES + 1):
                return False
        return isinstance(_read(path), dict)
    except (OSError, MissionError):
        return False


def describe_fleet(fleet: FleetMission) -> str:
    """One line: '<name>, fleet of N vehicles (a, b, ...), share S; <obstacles of the first>'."""
    shown = ", ".join(fleet.ids[:8]) + (", ..." if len(fleet.ids) > 8 else "")
    first = describe_mission(fleet.vehicles[0].mission).split(", ", 2)[-1]
    return (f"{fleet.name}, fleet of {len(fleet.vehicles)} vehicle"
            f"{'' if len(fleet.vehicles) == 1 else 's'} ({shown}), share {fleet.share:g}, {first}")
