"""Mission YAML -> validated frozen objects. The one mission parser.

`load_mission(path)` reads a file, `parse_mission(text)` a string; both validate
everything and raise MissionError, whose str() is one line naming the file, the field
(dotted path such as `obstacles[1].radius`) and the offending value. Arrays in the
returned objects are read-only numpy arrays, units m, m/s, m/s^2, frame local ENU.
`dump_mission(mission)` writes YAML text that loads back to an equal mission.
Format and limits: docs/missions.md.

The parts: mission_model (the objects, the limits, the obstacles' motion), mission_yaml
(safe YAML reading), mission_check (validation), mission_dump (writing). This module
re-exports their public names: import from here.
"""

from __future__ import annotations

from vosc_mission.mission_check import (
    mission_from_dict,
)
from vosc_mission.mission_dump import (
    describe_mission,
    dump_mission,
    mission_to_dict,
)
from vosc_mission.mission_model import (
    FRAMES,
    MAX_ACCEL,
    MAX_ACCEPTANCE,
    MAX_BODY_RADIUS,
    MAX_COORD,
    MAX_DEPTH,
    MAX_EVENTS,
    MAX_FILE_BYTES,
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
)
from vosc_mission.mission_yaml import (
    load_mission,
    parse_mission,
)

__all__ = [
    "FRAMES",
    "MAX_ACCEL",
    "MAX_ACCEPTANCE",
    "MAX_BODY_RADIUS",
    "MAX_COORD",
    "MAX_DEPTH",
    "MAX_EVENTS",
    "MAX_FILE_BYTES",
    "MAX_HOLD_S",
    "MAX_OBSTACLES",
    "MAX_RADIUS",
    "MAX_RANGE",
    "MAX_SPEED",
    "MAX_WAYPOINTS",
    "MIN_FREE_FRACTION",
    "MIN_LEG",
    "Mission",
    "MissionError",
    "ObstacleSpec",
    "Perception",
    "RANDOM_CLEARANCE",
    "RandomObstacles",
    "describe_mission",
    "dump_mission",
    "load_mission",
    "mission_from_dict",
    "mission_to_dict",
    "parse_mission",
]
