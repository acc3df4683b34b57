"""Waypoint attributes in the mission file: [x, y, z] or {position, hold_s, speed,
acceptance_radius}; validated like every field (one line naming file, field, value)."""

from __future__ import annotations

import copy
from typing import Any

import pytest
import yaml

from vosc_mission.core.route import WaypointSpec
from vosc_mission.mission import MissionError, dump_mission, parse_mission

BASE: dict[str, Any] = {
    "name": "wp",
    "frame": "local_enu",
    "vehicle": {"max_speed": 5.0, "max_accel": 5.0, "body_radius": 0.3, "sensing_range": 15.0},
    "planner": {"cruise_speed": 4.0},
    "route": [[0, 0, 10], {"position": [50, 0, 10], "hold_s": 2.5, "speed": 2.0,
                           "acceptance_radius": 0.5}, [0, 0, 10]],
}


def parse(doc: dict[str, Any]):
    return parse_mission(yaml.safe_dump(doc, sort_keys=False), "wp.yaml")


def test_mapping_waypoints_parse_and_round_trip() -> None:
    m = parse(BASE)
    assert m.route.tolist() == [[0, 0, 10], [50, 0, 10], [0, 0, 10]]
    assert m.waypoints == (WaypointSpec(), WaypointSpec(2.5, 2.0, 0.5), WaypointSpec())
    assert parse_mission(dump_mission(m)) == m


def test_plain_and_default_mappings_keep_todays_mission() -> None:
    plain = copy.deepcopy(BASE)
    plain["route"] = [[0, 0, 10], [50, 0, 10], [0, 0, 10]]
    same = copy.deepcopy(BASE)
    same["route"] = [[0, 0, 10], {"position": [50, 0, 10]}, {"position": [0, 0, 10]}]
    assert parse(plain).waypoints == () and parse(same) == parse(plain)


BAD = [
    ({"position": [50, 0, 10], "hold_s": -1}, "route[1].hold_s", ">= 0"),
    ({"position": [50, 0, 10], "hold_s": "long"}, "route[1].hold_s", "number"),
    ({"position": [50, 0, 10], "hold_s": 1e9}, "route[1].hold_s", "<="),
    ({"position": [50, 0, 10], "speed": 0}, "route[1].speed", "> 0"),
    ({"position": [50, 0, 10], "speed": 4.5}, "route[1].speed", "cruise speed"),
    ({"position": [50, 0, 10], "speed": float("nan")}, "route[1].speed", "finite"),
    ({"position": [50, 0, 10], "acceptance_radius": 0}, "route[1].acceptance_radius", "> 0"),
    ({"position": [50, 0, 10], "acceptance_radius": [1]}, "route[1].acceptance_radius",
     "number"),
    ({"position": [50, 0, 10], "hold": 3}, "route[1].hold", "did you mean 'hold_s'"),
    ({"hold_s": 3}, "route[1].position", "missing"),
    ({"position": [50, 0]}, "route[1].position", "3 coordinates"),
    ({"position": [0, 0, 10]}, "route[1]", "coincides"),
]


@pytest.mark.parametrize(("value", "field", "word"), BAD, ids=[b[1] + ":" + str(b[0])[:30]
                                                                for b in BAD])
def test_bad_waypoint_names_the_field(value: Any, field: str, word: str) -> None:
    doc = copy.deepcopy(BASE)
    doc["route"][1] = value
    with pytest.raises(MissionError) as info:
        parse(doc)
    msg = str(info.value)
    assert info.value.field == field, msg
    assert msg.startswith(f"wp.yaml: {field}: ") and word in msg, msg
    assert "\n" not in msg


@pytest.mark.parametrize(("key", "value"), [("hold_s", 3), ("speed", 1.0)])
def test_the_goal_takes_no_hold_and_no_leg_speed(key: str, value: float) -> None:
    doc = copy.deepcopy(BASE)
    doc["route"][2] = {"position": [0, 0, 10], key: value}
    with pytest.raises(MissionError) as info:
        parse(doc)
    assert info.value.field == f"route[2].{key}"


def test_leg_speed_up_to_max_speed_without_a_cruise_speed() -> None:
    doc = copy.deepcopy(BASE)
    del doc["planner"]
    doc["route"][1]["speed"] = 5.0
    assert parse(doc).waypoints[1].speed == 5.0
    doc["route"][1]["speed"] = 5.5
    with pytest.raises(MissionError, match="route\\[1\\].speed"):
        parse(doc)
