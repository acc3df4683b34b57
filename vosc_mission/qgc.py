"""QGroundControl `.plan` files <-> missions (local ENU about a home position).

A `.plan` is JSON (QGroundControl's plan file format, version 1, mission version 2).
`read_plan(path)` validates one and returns a `Plan`; `plan_to_mission(plan, home)` makes
a validated Mission of it (route in local ENU m about `home`, default the plan's
plannedHomePosition); `mission_to_plan(mission, home)` writes the plan dictionary that
QGroundControl opens. Conversions: vosc_mission.geodetic (WGS84, z = altitude above home).

Read from the plan: SimpleItem NAV_TAKEOFF (22, only as the first position: the start,
route[0]; latitude/longitude null or 0 = home) and NAV_WAYPOINT (16: params[4..6]
latitude, longitude, altitude; params[0] hold s, params[1] acceptance radius m),
DO_CHANGE_SPEED (178: params[1] m/s for the legs that follow), frames 3 (altitude
relative to home) and 0 (AMSL: minus the home altitude); NAV_LAND (21) and
NAV_RETURN_TO_LAUNCH (20) are noted and skipped (vosc lands at the goal), as are the
other commands >= 100 (camera, gimbal, conditions); ComplexItems (surveys, corridors),
other navigation commands and frames are refused. Every refusal is a PlanError, one line
naming the file, the field (`mission.items[3].params[4]`) and the value.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vosc_mission import geodetic

MAX_PLAN_BYTES = 16 << 20  # 16 MiB: a plan of 10000 waypoints is ~3 MiB
MAX_ITEMS = 20000
MAX_ALT = 1e5  # m, |altitude| bound
CMD_WAYPOINT, CMD_TAKEOFF, CMD_LAND, CMD_RTL, CMD_CHANGE_SPEED = 16, 22, 21, 20, 178
FRAME_GLOBAL, FRAME_MISSION, FRAME_RELATIVE = 0, 2, 3
DEFAULT_SPEED = 5.0  # m/s, cruise speed when the plan gives no hoverSpeed
# The vehicle an imported mission gets (edit the YAML for the real airframe):
DEFAULT_VEHICLE = {"max_accel": 3.0, "body_radius": 0.5, "sensing_range": 15.0}
PX4_FIRMWARE, QUADROTOR = 12, 2  # MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR


class PlanError(ValueError):
    """A plan that cannot be read or converted. str(): one line, file: field: problem."""

    def __init__(self, source: str, field_path: str, message: str) -> None:
        self.source, self.field = _line(source), _line(field_path)
        self.message = _line(message)
        super().__init__(f"{self.source}: {self.field}: {self.message}")


def _line(text: Any) -> str:
    """Printable one-line text (whitespace runs collapsed, control characters escaped)."""
    text = " ".join(str(text).split())
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


@dataclass(frozen=True)
class PlanPoint:
    """One position of the route, as the plan gives it."""

    llh: tuple[float, float, float]  # lat deg, lon deg, alt m above the plan's home
    amsl: bool = False  # the plan gave the altitude AMSL (frame 0), not above home
    hold_s: float = 0.0
    acceptance_radius: float | None = None  # m
    speed: float | None = None  # m/s of the leg that starts here (None: cruise)
    item: int = 0  # index in mission.items


@dataclass(frozen=True)
class Plan:
    home: tuple[float, float, float]  # plannedHomePosition: lat deg, lon deg, alt m AMSL
    points: tuple[PlanPoint, ...]
    hover_speed: float  # m/s
    notes: tuple[str, ...] = field(default=())  # what was skipped, one line each
    source: str = "<plan>"


def _show(value: Any) -> str:
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, message: str) -> PlanError:
        return PlanError(self.source, path, message)

    def get(self, obj: Any, key: str, path: str, kind: type | tuple[type, ...]) -> Any:
        if not isinstance(obj, dict):
            raise self.fail(path, f"must be a JSON object, got {_show(obj)}")
        if key not in obj:
            raise self.fail(f"{path}.{key}" if path else key, "missing required field")
        value = obj[key]
        if not isinstance(value, kind) or isinstance(value, bool) and bool not in (
                kind if isinstance(kind, tuple) else (kind,)):
            raise self.fail(f"{path}.{key}" if path else key,
                            f"must be {_kind_name(kind)}, got {_show(value)}")
        return value

    def number(self, value: Any, path: str, lo: float, hi: float, unit: str = "") -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(path, f"must be a number, got {_show(value)}")
        try:
            x = float(value)
        except OverflowError:
            raise self.fail(path, f"absurdly large number {_show(value)}") from None
        if not math.isfinite(x) or not lo <= x <= hi:
            raise self.fail(path, f"must be in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}, "
                            f"got {_show(value)}")
        return x


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {dict: "a JSON object", list: "a JSON array", str: "a string", int: "an integer",
             float: "a number", bool: "a boolean"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _no_constants(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, value in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = value
    return out


def read_plan(path: str | Path) -> Plan:
    """Read and validate a `.plan` file. Raises PlanError (never another error)."""
    source = str(path)
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise PlanError(source, "<file>", "not a regular file")
        if st.st_size > MAX_PLAN_BYTES:
            raise PlanError(source, "<file>", f"file too large ({st.st_size} bytes > "
                            f"{MAX_PLAN_BYTES})")
        with open(path, "rb") as fh:
            raw = fh.read(MAX_PLAN_BYTES + 1)
    except FileNotFoundError:
        raise PlanError(source, "<file>", "no such file") from None
    except PermissionError:
        raise PlanError(source, "<file>", "permission denied") from None
    except OSError as e:
        raise PlanError(source, "<file>", f"cannot read ({e.strerror or e})") from None
    return parse_plan(raw, source)


def parse_plan(raw: bytes | str, source: str = "<plan>") -> Plan:
    """Validate plan JSON given as bytes or text. Raises PlanError."""
    if len(raw) > MAX_PLAN_BYTES:
        raise PlanError(source, "<file>", f"too large (> {MAX_PLAN_BYTES} bytes)")
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise PlanError(source, "<file>", f"not UTF-8 text (offset {e.start})") from None
    try:
        doc = json.loads(raw, parse_constant=_no_constants, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as e:
        raise PlanError(source, f"line {e.lineno} column {e.colno}",
                        f"not JSON: {e.msg}") from None
    except ValueError as e:  # NaN/Infinity, duplicate keys, huge integers
        raise PlanError(source, "<json>", str(e)) from None
    except RecursionError:
        raise PlanError(source, "<json>", "nesting too deep") from None
    return plan_from_json(doc, source)


def plan_from_json(doc: Any, source: str = "<plan>") -> Plan:
    """Validate an already-decoded plan document. Raises PlanError."""
    r = _Reader(source)
    if not isinstance(doc, dict):
        raise r.fail("<document>", f"must be a JSON object, got {_show(doc)}")
    kind = r.get(doc, "fileType", "", str)
    if kind != "Plan":
        raise r.fail("fileType", f"must be 'Plan' (a QGroundControl plan), got {_show(kind)}")
    mission = r.get(doc, "mission", "", dict)
    home_raw = r.get(mission, "plannedHomePosition", "mission", list)
    if len(home_raw) != 3:
        raise r.fail("mission.plannedHomePosition",
                     f"must be [lat, lon, alt], got {_show(home_raw)}")
    home = _llh(r, home_raw, "mission.plannedHomePosition", geodetic.MAX_HOME_ALT)
    hover = mission.get("hoverSpeed", DEFAULT_SPEED)
    hover = r.number(hover, "mission.hoverSpeed", 0.01, 100.0, "m/s")
    items = r.get(mission, "items", "mission", list)
    if len(items) > MAX_ITEMS:
        raise r.fail("mission.items", f"too many items ({len(items)} > {MAX_ITEMS})")
    points: list[PlanPoint] = []
    notes: list[str] = []
    speed: float | None = None
    for i, item in enumerate(items):
        path = f"mission.items[{i}]"
        kind = r.get(item, "type", path, str)
        if kind != "SimpleItem":
            what = item.get("complexItemType", kind) if isinstance(item, dict) else kind
            raise r.fail(path + ".type", f"{_show(what)} items are not supported (only "
                         "SimpleItem waypoints and take-off): flatten it in QGroundControl")
        cmd = r.get(item, "command", path, int)
        params = r.get(item, "params", path, list)
        if len(params) != 7:
            raise r.fail(path + ".params", f"must have 7 entries, got {len(params)}")
        if cmd == CMD_CHANGE_SPEED:
            value = params[1]
            if value is not None and value != -1:  # -1: no change
                speed = r.number(value, path + ".params[1]", 0.01, 100.0, "m/s")
            continue
        if cmd in (CMD_LAND, CMD_RTL):
            notes.append(f"{path}: command {cmd} ({'land' if cmd == CMD_LAND else 'return'}"
                         ") skipped: vosc lands at the goal (fly-mission --on-exit land)")
            continue
        if cmd not in (CMD_WAYPOINT, CMD_TAKEOFF):
            if cmd >= 100:
                notes.append(f"{path}: command {cmd} skipped (not a position)")
                continue
            raise r.fail(path + ".command", f"navigation command {cmd} is not supported "
                         "(only 16 waypoint, 22 take-off, 20/21 skipped)")
        frame = r.get(item, "frame", path, int)
        if frame not in (FRAME_RELATIVE, FRAME_GLOBAL):
            raise r.fail(path + ".frame", f"must be 3 (altitude relative to home) or 0 (AMSL), "
                         f"got {frame}")
        if cmd == CMD_TAKEOFF:
            if points:
                raise r.fail(path + ".command", "a take-off after the first position: the "
                             "route starts at the take-off")
            if all(params[k] in (None, 0) for k in (4, 5)):  # take-off above home
                params = [*params[:4], home[0], home[1], params[6]]
        llh = _llh(r, params[4:7], path + ".params", MAX_ALT, first=4)
        if frame == FRAME_GLOBAL:
            llh = (llh[0], llh[1], llh[2] - home[2])
        hold, radius = 0.0, None
        if cmd == CMD_WAYPOINT:
            if params[0] is not None:
                hold = r.number(params[0], path + ".params[0]", 0.0, 3600.0, "s")
            if params[1] not in (None, 0):  # 0: the autopilot's default
                radius = r.number(params[1], path + ".params[1]", 0.01, 100.0, "m")
        if points and speed is not None:  # the leg to this point flies at the speed in force
            points[-1] = dataclasses.replace(points[-1], speed=speed)
        points.append(PlanPoint(llh, frame == FRAME_GLOBAL, hold, radius, None, i))
    if len(points) < 2:
        raise r.fail("mission.items", f"needs at least 2 positions (take-off or waypoints), "
                     f"got {len(points)}")
    return Plan(home, tuple(points), hover, tuple(notes), source)


def _llh(r: _Reader, values: list[Any], path: str, max_alt: float,
         first: int = 0) -> tuple[float, float, float]:
    lat = r.number(values[0], f"{path}[{first}]", -90.0, 90.0, "deg latitude")
    if abs(lat) == 90.0:
        raise r.fail(f"{path}[{first}]", "latitude at a pole (east is undefined there), "
                     f"got {_show(values[0])}")
    lon = r.number(values[1], f"{path}[{first + 1}]", -180.0, 180.0, "deg longitude")
    alt = r.number(values[2], f"{path}[{first + 2}]", -max_alt, max_alt, "m")
    return lat, lon, alt


# ---------------------------------------------------------------- plan -> mission


def _mission_name(source: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9 _.\-]", "-", Path(source).stem)[:80].lstrip(" _.-")
    return stem or "imported-plan"


def plan_to_mission(plan: Plan, home: tuple[float, float, float] | None = None,
                    name: str | None = None) -> tuple[Any, tuple[str, ...]]:
    """(Mission in local ENU about `home` (default: the plan's), notes). Raises PlanError.

    z = altitude above home: a relative altitude as given, an AMSL one minus home's
    altitude. The vehicle: max_speed = the plan's hoverSpeed (the cruise speed),
    DEFAULT_VEHICLE for the rest; no obstacles (the plan has none)."""
    from vosc_mission.mission import MissionError, mission_from_dict

    origin = plan.home if home is None else tuple(float(c) for c in home)
    cruise = plan.hover_speed
    notes = list(plan.notes)
    llh = np.array([
        (p.llh[0], p.llh[1], p.llh[2] + (plan.home[2] - origin[2] if p.amsl else 0.0))
        for p in plan.points
    ])
    enu = geodetic.to_enu(llh, np.array(origin))
    route: list[Any] = []
    for k, (p, xyz) in enumerate(zip(plan.points, enu.tolist(), strict=True)):
        attrs: dict[str, Any] = {}
        if p.hold_s > 0 and k == len(plan.points) - 1:
            notes.append(f"mission.items[{p.item}]: hold {p.hold_s:g} s at the goal skipped "
                         "(the mission ends there)")
        elif p.hold_s > 0:
            attrs["hold_s"] = p.hold_s
        if p.acceptance_radius is not None:
            attrs["acceptance_radius"] = p.acceptance_radius
        if p.speed is not None and not math.isclose(p.speed, cruise, rel_tol=1e-9):
            if p.speed > cruise:
                raise PlanError(plan.source, f"mission.items[{p.item}]", f"leg speed "
                                f"{p.speed:g} m/s above the plan's hoverSpeed {cruise:g} m/s "
                                "(the mission's cruise speed): raise hoverSpeed")
            attrs["speed"] = p.speed
        route.append({"position": xyz, **attrs} if attrs else xyz)
    doc = {
        "name": name or _mission_name(plan.source),
        "frame": "local_enu",
        "home": [float(c) for c in origin],
        "vehicle": {"max_speed": cruise, **DEFAULT_VEHICLE},
        "route": route,
    }
    try:
        mission = mission_from_dict(doc, plan.source)
    except MissionError as e:  # name the plan's item, not the route index it became
        where = re.match(r"route\[(\d+)\](.*)", e.field)
        field_path = e.field
        if where is not None and int(where.group(1)) < len(plan.points):
            field_path = f"mission.items[{plan.points[int(where.group(1))].item}]"
        raise PlanError(plan.source, field_path, e.message) from None
    return mission, tuple(notes)


# ---------------------------------------------------------------- mission -> plan


def _item(seq: int, command: int, frame: int, params: list[Any], alt: float | None = None
          ) -> dict[str, Any]:
    item: dict[str, Any] = {"autoContinue": True, "command": command, "doJumpId": seq,
                            "frame": frame, "params": params, "type": "SimpleItem"}
    if alt is not None:  # what QGroundControl writes itself for a relative altitude
        item = {"AMSLAltAboveTerrain": None, "Altitude": alt, "AltitudeMode": 1, **item}
    return item


def mission_to_plan(mission: Any, home: tuple[float, float, float] | None = None
                    ) -> dict[str, Any]:
    """The plan dictionary (json.dump it) of a mission's route about `home` (default: the
    mission's `home`). route[0] becomes the take-off (a waypoint when it has a hold or an
    acceptance radius), the others waypoints with their hold and acceptance radius, leg
    speeds DO_CHANGE_SPEED items; altitudes relative to home (frame 3). Obstacles, the
    geofence box and the vehicle's limits have no place in a plan and are not written."""
    origin = mission.home if home is None else home
    if origin is None:
        raise ValueError("no home position: give one (the mission has no `home`)")
    origin = np.asarray(origin, float)
    llh = geodetic.from_enu(mission.route, origin)
    specs = mission.waypoints or (None,) * len(mission.route)
    cruise = float(mission.planner.cruise_speed or mission.vehicle.max_speed)
    items: list[dict[str, Any]] = []
    current = cruise
    for k, (point, spec) in enumerate(zip(llh.tolist(), specs, strict=True)):
        lat, lon, alt = point
        hold = float(spec.hold_s) if spec is not None else 0.0
        radius = spec.acceptance_radius if spec is not None else None
        if k == 0 and hold == 0 and radius is None:
            items.append(_item(len(items) + 1, CMD_TAKEOFF, FRAME_RELATIVE,
                               [0, 0, 0, None, lat, lon, alt], alt))
        else:
            items.append(_item(len(items) + 1, CMD_WAYPOINT, FRAME_RELATIVE,
                               [hold, float(radius or 0), 0, None, lat, lon, alt], alt))
        if k < len(mission.route) - 1:
            speed = float(spec.speed) if spec is not None and spec.speed is not None else cruise
            if speed != current:
                items.append(_item(len(items) + 1, CMD_CHANGE_SPEED, FRAME_MISSION,
                                   [1, speed, -1, 0, 0, 0, 0]))
                current = speed
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": PX4_FIRMWARE,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": cruise,
            "items": items,
            "plannedHomePosition": [float(c) for c in origin],
            "vehicleType": QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def dump_plan(plan: dict[str, Any]) -> str:
    """JSON text of a plan dictionary (no NaN: QGroundControl writes null for unused)."""
    return json.dumps(plan, indent=4, allow_nan=False) + "\n"
