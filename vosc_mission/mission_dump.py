"""Writing missions: `mission_to_dict` (plain data), `dump_mission` (YAML text that loads
back to an equal mission) and `describe_mission` (a one-line summary)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import yaml

from vosc_mission.core.route import WaypointSpec
from vosc_mission.mission_model import (
    Mission,
    _one_line,
)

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
