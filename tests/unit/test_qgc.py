"""QGroundControl plans and geodetic missions: round trips, known values, hostile input."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from vosc_mission import geodetic, qgc
from vosc_mission.cli import app
from vosc_mission.core.route import WaypointSpec
from vosc_mission.mission import MissionError, load_mission, mission_from_dict, parse_mission

REPO = Path(__file__).resolve().parents[2]
HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
CM = 0.01  # m, the round-trip tolerance
runner = CliRunner()

MISSION_WITH_ATTRIBUTES: dict[str, Any] = {
    "name": "attrs",
    "frame": "local_enu",
    "vehicle": {"max_speed": 6.0, "max_accel": 3.0, "body_radius": 0.3, "sensing_range": 15.0},
    "route": [
        [0, 0, 5],
        {"position": [40, 10, 12], "hold_s": 3, "acceptance_radius": 0.8},
        {"position": [80, -30, 20], "speed": 2.5},
        {"position": [120, -30, 20], "speed": 2.5},
        [150, 0, 8],
        {"position": [0, 0, 5], "acceptance_radius": 0.4},
    ],
    "obstacles": [],
    "planner": {"cruise_speed": 4.0},
}


def _same(a, b, tol: float = CM) -> None:
    """Routes within tol (m), every other route attribute equal."""
    assert a.route.shape == b.route.shape
    err = float(np.max(np.abs(a.route - b.route)))
    assert err <= tol, f"route differs by {err} m"
    assert a.waypoints == b.waypoints


def _plan_doc(items: list[dict[str, Any]] | None = None, **mission: Any) -> dict[str, Any]:
    lat, lon, alt = HOME
    if items is None:
        items = [
            {"type": "SimpleItem", "command": 22, "frame": 3, "doJumpId": 1, "autoContinue": True,
             "params": [0, 0, 0, None, lat, lon, 10]},
            {"type": "SimpleItem", "command": 16, "frame": 3, "doJumpId": 2, "autoContinue": True,
             "params": [0, 0, 0, None, lat + 0.001, lon, 10]},
            {"type": "SimpleItem", "command": 16, "frame": 3, "doJumpId": 3, "autoContinue": True,
             "params": [0, 0, 0, None, lat + 0.001, lon + 0.001, 15]},
        ]
    body = {"version": 2, "firmwareType": 12, "vehicleType": 2, "hoverSpeed": 5,
            "plannedHomePosition": [lat, lon, alt], "items": items}
    body.update(mission)
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl", "mission": body,
            "geoFence": {"circles": [], "polygons": [], "version": 2},
            "rallyPoints": {"points": [], "version": 2}}


# ------------------------------------------------------------------ conversions


def test_known_values_against_the_meridian_radius() -> None:
    """0.001 deg north at 47.4 deg is M * dlat (WGS84 meridional radius), z the altitude."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    lat = math.radians(47.4)
    m_radius = a * (1 - e2) / (1 - e2 * math.sin(lat) ** 2) ** 1.5
    enu = geodetic.to_enu(np.array([[47.401, 8.5, 30.0]]), np.array([47.4, 8.5, 500.0]))[0]
    assert enu[1] == pytest.approx(m_radius * math.radians(0.001), abs=0.01)  # ~111.2 m
    assert abs(enu[0]) < 1e-3 and enu[2] == 30.0


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(st.floats(-85, 85), st.floats(-180, 180), st.floats(-400, 5000),
       st.lists(st.tuples(st.floats(-5e4, 5e4), st.floats(-5e4, 5e4), st.floats(-500, 3000)),
                min_size=1, max_size=20))
def test_enu_geodetic_round_trip_within_a_micrometre_scale(lat, lon, alt, points) -> None:
    enu = np.array(points)
    home = np.array([lat, lon, alt])
    back = geodetic.to_enu(geodetic.from_enu(enu, home), home)
    assert float(np.max(np.abs(back - enu))) < 1e-5


# ------------------------------------------------------------------ plan round trips


@pytest.mark.parametrize("path", sorted(p for p in (REPO / "missions").rglob("*.yaml")
                                        if not p.name.startswith("fleet_")) +
                         [REPO / "tests/data/fly_e2e_out_and_back.yaml"], ids=lambda p: p.name)
def test_import_of_export_is_the_route_within_1_cm(path: Path) -> None:
    m = load_mission(path)
    plan = qgc.parse_plan(qgc.dump_plan(qgc.mission_to_plan(m, HOME)), "x.plan")
    back, notes = qgc.plan_to_mission(plan)
    _same(back, m)
    assert notes == ()
    assert back.home.tolist() == list(HOME)


def test_round_trip_keeps_holds_speeds_and_acceptance_radii() -> None:
    m = mission_from_dict(MISSION_WITH_ATTRIBUTES)
    plan = qgc.mission_to_plan(m, HOME)
    commands = [i["command"] for i in plan["mission"]["items"]]
    assert commands == [22, 16, 16, 178, 16, 16, 178, 16]  # speed 2.5 from route[2], back to 4
    assert plan["mission"]["hoverSpeed"] == 4.0
    back, _ = qgc.plan_to_mission(qgc.parse_plan(qgc.dump_plan(plan), "x.plan"))
    _same(back, m)
    assert back.waypoints[2] == WaypointSpec(speed=2.5)


def test_an_imported_mission_survives_export_and_import_whole(tmp_path: Path) -> None:
    (tmp_path / "p.plan").write_text(json.dumps(_plan_doc()))
    m1, _ = qgc.plan_to_mission(qgc.read_plan(tmp_path / "p.plan"))
    m2, _ = qgc.plan_to_mission(qgc.parse_plan(qgc.dump_plan(qgc.mission_to_plan(m1)), "p.plan"))
    _same(m2, m1)
    assert m2 == type(m1)(**{**m1.__dict__, "route": m2.route})  # every other field equal


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.floats(-80, 80), st.floats(-179, 179), st.floats(-100, 3000),
       st.lists(st.tuples(st.floats(-2e4, 2e4), st.floats(-2e4, 2e4), st.floats(0, 500)),
                min_size=2, max_size=30))
def test_round_trip_of_random_routes_within_1_cm(lat, lon, alt, points) -> None:
    route = np.array(points)
    legs = np.linalg.norm(np.diff(route, axis=0), axis=1)
    if (legs < 0.05).any():
        return
    m = mission_from_dict({**MISSION_WITH_ATTRIBUTES, "route": route.tolist(), "planner": None})
    home = (lat, lon, alt)
    back, _ = qgc.plan_to_mission(qgc.parse_plan(qgc.dump_plan(qgc.mission_to_plan(m, home))))
    _same(back, m)


def test_plan_reading_details() -> None:
    lat, lon, _ = HOME
    items = [
        {"type": "SimpleItem", "command": 22, "frame": 3, "params": [15, 0, 0, None, 0, 0, 10]},
        {"type": "SimpleItem", "command": 206, "frame": 2, "params": [0] * 7},  # camera trigger
        {"type": "SimpleItem", "command": 16, "frame": 0,  # AMSL altitude
         "params": [4, 0.7, 0, None, lat + 0.0005, lon, 488.0 + 20]},
        {"type": "SimpleItem", "command": 16, "frame": 3, "params": [9, 0, 0, None, lat, lon, 20]},
        {"type": "SimpleItem", "command": 21, "frame": 3, "params": [0, 0, 0, None, lat, lon, 0]},
    ]
    plan = qgc.plan_from_json(_plan_doc(items), "p.plan")
    m, notes = qgc.plan_to_mission(plan)
    assert m.route[0].tolist() == [0.0, 0.0, 10.0]  # take-off at 0/0 = above home
    assert m.route[1][2] == pytest.approx(20.0) and m.route[1][1] == pytest.approx(55.6, abs=0.1)
    assert m.waypoints[1] == WaypointSpec(hold_s=4.0, acceptance_radius=0.7)
    assert m.waypoints[2] == WaypointSpec()  # the hold at the goal is dropped, and said so
    assert len(notes) == 3 and "items[1]" in notes[0] and "hold 9 s" in notes[2]
    # another home: the same relative altitudes, the AMSL one re-referenced
    m2, _ = qgc.plan_to_mission(plan, (lat, lon, 478.0))
    assert m2.route[0][2] == 10.0 and m2.route[1][2] == pytest.approx(30.0)


# ------------------------------------------------------------------ hostile plans


def _mutate(fn) -> str:
    doc = _plan_doc()
    fn(doc)
    return json.dumps(doc)


_ITEMS = "mission.items"
HOSTILE = [
    ("not json", "{\"fileType\": ", "line 1 column 14"),
    ("nan", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(4, "X"))
     .replace('"X"', "NaN"), "<json>"),
    ("infinity", json.dumps(_plan_doc()).replace('"hoverSpeed": 5', '"hoverSpeed": Infinity'),
     "<json>"),
    ("1e400", json.dumps(_plan_doc()).replace('"hoverSpeed": 5', '"hoverSpeed": 1e400'),
     "mission.hoverSpeed"),
    ("duplicate key", json.dumps(_plan_doc()).replace('"version": 1', '"version": 1, "version": 1'),
     "<json>"),
    ("top level list", "[1, 2]", "<document>"),
    ("not a plan", json.dumps({"fileType": "GeoFence"}), "fileType"),
    ("no mission", json.dumps({"fileType": "Plan"}), "mission"),
    ("no home", _mutate(lambda d: d["mission"].pop("plannedHomePosition")),
     "mission.plannedHomePosition"),
    ("home of 2", _mutate(lambda d: d["mission"].__setitem__("plannedHomePosition", [1, 2])),
     "mission.plannedHomePosition"),
    ("home lat 95", _mutate(lambda d: d["mission"]["plannedHomePosition"].__setitem__(0, 95)),
     "mission.plannedHomePosition[0]"),
    ("no items", _mutate(lambda d: d["mission"].pop("items")), "mission.items"),
    ("items not a list", _mutate(lambda d: d["mission"].__setitem__("items", {})), "mission.items"),
    ("item not an object", _mutate(lambda d: d["mission"]["items"].__setitem__(1, 7)),
     f"{_ITEMS}[1]"),
    ("lat 95", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(4, 95.0)),
     f"{_ITEMS}[1].params[4]"),
    ("lon -200", _mutate(lambda d: d["mission"]["items"][2]["params"].__setitem__(5, -200)),
     f"{_ITEMS}[2].params[5]"),
    ("lat null", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(4, None)),
     f"{_ITEMS}[1].params[4]"),
    ("alt string", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(6, "10")),
     f"{_ITEMS}[1].params[6]"),
    ("alt boolean", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(6, True)),
     f"{_ITEMS}[1].params[6]"),
    ("alt 1e6", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(6, 1e6)),
     f"{_ITEMS}[1].params[6]"),
    ("6 params", _mutate(lambda d: d["mission"]["items"][1]["params"].pop()), f"{_ITEMS}[1].params"),
    ("no command", _mutate(lambda d: d["mission"]["items"][1].pop("command")),
     f"{_ITEMS}[1].command"),
    ("command float", _mutate(lambda d: d["mission"]["items"][1].__setitem__("command", 16.0)),
     f"{_ITEMS}[1].command"),
    ("loiter", _mutate(lambda d: d["mission"]["items"][1].__setitem__("command", 17)),
     f"{_ITEMS}[1].command"),
    ("terrain frame", _mutate(lambda d: d["mission"]["items"][1].__setitem__("frame", 10)),
     f"{_ITEMS}[1].frame"),
    ("survey", _mutate(lambda d: d["mission"]["items"].__setitem__(
        1, {"type": "ComplexItem", "complexItemType": "survey"})), f"{_ITEMS}[1].type"),
    ("late take-off", _mutate(lambda d: d["mission"]["items"][2].__setitem__("command", 22)),
     f"{_ITEMS}[2].command"),
    ("one position", _mutate(lambda d: d["mission"].__setitem__(
        "items", d["mission"]["items"][:1])), _ITEMS),
    ("hold -1", _mutate(lambda d: d["mission"]["items"][1]["params"].__setitem__(0, -1)),
     f"{_ITEMS}[1].params[0]"),
    ("speed nan-ish", _mutate(lambda d: d["mission"]["items"].insert(1, {
        "type": "SimpleItem", "command": 178, "frame": 2, "params": [1, -5, -1, 0, 0, 0, 0]})),
     f"{_ITEMS}[1].params[1]"),
    ("speed above hover", _mutate(lambda d: d["mission"]["items"].insert(1, {
        "type": "SimpleItem", "command": 178, "frame": 2, "params": [1, 12, -1, 0, 0, 0, 0]})),
     f"{_ITEMS}[0]"),
    ("same point twice", _mutate(lambda d: d["mission"]["items"].insert(
        2, copy.deepcopy(d["mission"]["items"][1]))), f"{_ITEMS}[2]"),
    ("far away", _mutate(lambda d: d["mission"]["items"][2]["params"].__setitem__(4, -40.0)),
     f"{_ITEMS}[2]"),
    ("deep nesting", "[" * 100_000 + "]" * 100_000, "<json>"),
    ("not utf-8", b"\xff\xfe{}", "<file>"),
    ("empty", "", "line 1 column 1"),
]


@pytest.mark.parametrize("text,where", [(t, w) for _, t, w in HOSTILE],
                         ids=[n for n, _, _ in HOSTILE])
def test_hostile_plans_give_one_line_naming_the_field(text, where: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.plan"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(qgc.PlanError) as info:
        qgc.plan_to_mission(qgc.read_plan(path))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {where}: "), message
    result = runner.invoke(app, ["import-plan", str(path), "--out", str(tmp_path / "m.yaml")])
    assert result.exit_code == 2, result.output
    assert result.output.strip() == message  # the same line, nothing else (no traceback)
    assert not (tmp_path / "m.yaml").exists()


def test_file_problems(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for path, why in ((tmp_path / "none.plan", "no such file"), (tmp_path, "not a regular file")):
        with pytest.raises(qgc.PlanError, match=why):
            qgc.read_plan(path)
    big = tmp_path / "big.plan"
    big.write_text(json.dumps(_plan_doc()))
    monkeypatch.setattr(qgc, "MAX_PLAN_BYTES", 100)
    with pytest.raises(qgc.PlanError, match="too large"):
        qgc.read_plan(big)


# ------------------------------------------------------------------ geodetic missions


GEODETIC = """
name: geo
frame: geodetic
home: [47.397742, 8.545594, 488.0]
vehicle: {max_speed: 5, max_accel: 3, body_radius: 0.3, sensing_range: 15}
route:
  - [47.397742, 8.545594, 10]
  - {position: [47.398742, 8.545594, 20], hold_s: 2}
  - [47.398742, 8.547594, 20]
obstacles:
  - {id: a, position: [47.3982, 8.5456, 15], velocity: [1, 0, 0], radius: 2}
geofence: {min: [-50, -50, 0], max: [250, 250, 100]}
"""


def test_geodetic_mission_is_converted_once_at_load() -> None:
    m = parse_mission(GEODETIC, "geo.yaml")
    home = np.array([47.397742, 8.545594, 488.0])
    llh = [[47.397742, 8.545594, 10], [47.398742, 8.545594, 20], [47.398742, 8.547594, 20]]
    assert m.frame == "local_enu" and m.home.tolist() == home.tolist()
    assert np.array_equal(m.route, geodetic.to_enu(np.array(llh), home))
    assert m.route[1][1] == pytest.approx(111.19, abs=0.01) and m.waypoints[1].hold_s == 2.0
    assert m.obstacles[0].position[2] == 15.0 and m.obstacles[0].velocity.tolist() == [1, 0, 0]
    from vosc_mission.mission import dump_mission

    assert parse_mission(dump_mission(m)) == m  # written back as local ENU with its home


@pytest.mark.parametrize("old,new,where", [
    ("home: [47.397742, 8.545594, 488.0]\n", "", "home: missing required field"),
    ("[47.397742, 8.545594, 488.0]", "[91, 8.5, 488]", "home[0]: latitude"),
    ("[47.397742, 8.545594, 488.0]", "[47, 181, 488]", "home[1]: longitude"),
    ("[47.397742, 8.545594, 488.0]", "[47, 8, 20000]", "home[2]: altitude"),
    ("[47.397742, 8.545594, 488.0]", "[47, 8]", "home: must have 3"),
    ("[47.397742, 8.545594, 488.0]", "[.nan, 8, 0]", "home[0]: must be a finite number"),
    ("[47.398742, 8.547594, 20]", "[-90, 8.5, 20]", "route[2][0]: latitude"),
    ("[47.398742, 8.547594, 20]", "[47.39, 8.5, .inf]", "route[2][2]: must be a finite"),
    ("[47.398742, 8.547594, 20]", "[47.39, yes, 20]", "route[2][1]: must be a number"),
    ("[47.398742, 8.547594, 20]", "[48.5, 8.5, 20]", "route[2]: [48.5, 8.5, 20.0] is 1.2"),
    ("[47.3982, 8.5456, 15]", "[47.3982, 500, 15]", "obstacles[0].position[1]: longitude"),
    ("[47.398742, 8.547594, 20]", "[47.4, 8.6, 20]", "route[2]: waypoint [4"),  # geofence
    ("frame: geodetic", "frame: wgs84", "frame: must be one of local_enu, geodetic"),
])
def test_geodetic_mission_errors_name_the_field(old: str, new: str, where: str) -> None:
    with pytest.raises(MissionError) as info:
        parse_mission(GEODETIC.replace(old, new), "geo.yaml")
    assert str(info.value).startswith(f"geo.yaml: {where}"), str(info.value)


def test_home_in_a_local_mission_is_kept_and_checked() -> None:
    text = (REPO / "tests/data/fly_e2e.yaml").read_text()
    m = parse_mission(text + "\nhome: [47.4, 8.5, 500]\n")
    assert m.home.tolist() == [47.4, 8.5, 500.0] and m.route[0].tolist() == [0, 0, 2.5]
    with pytest.raises(MissionError, match="home\\[0\\]: latitude"):
        parse_mission(text + "\nhome: [100, 8.5, 500]\n", "f.yaml")


# ------------------------------------------------------------------ the commands


def test_cli_import_and_export(tmp_path: Path) -> None:
    plan = tmp_path / "p.plan"
    plan.write_text(json.dumps(_plan_doc()))
    out = tmp_path / "m.yaml"
    r = runner.invoke(app, ["import-plan", str(plan), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "3 waypoints" in r.output
    assert load_mission(out).home.tolist() == list(HOME)
    r = runner.invoke(app, ["import-plan", str(plan), "--out", str(out)])
    assert r.exit_code == 2 and "--force" in r.output
    r = runner.invoke(app, ["import-plan", str(plan), "--out", str(out), "--force",
                            "--home", "47.3977,8.5456,490", "--name", "field test"])
    assert r.exit_code == 0 and load_mission(out).name == "field test"
    back = tmp_path / "back.plan"
    r = runner.invoke(app, ["export-plan", str(out), "--out", str(back)])
    assert r.exit_code == 0, r.output
    doc = json.loads(back.read_text())
    assert doc["mission"]["plannedHomePosition"] == [47.3977, 8.5456, 490.0]
    local = REPO / "missions/paper_single_dynamic.yaml"
    r = runner.invoke(app, ["export-plan", str(local), "--out", str(tmp_path / "x.plan")])
    assert r.exit_code == 2 and "--home" in r.output
    for bad in ("47,8", "a,b,c", "nan,8,0", "95,8,0", "47,8,1e9"):
        r = runner.invoke(app, ["export-plan", str(local), "--out", str(tmp_path / "x.plan"),
                                "--home", bad])
        assert r.exit_code == 2 and r.output.startswith("--home: "), (bad, r.output)
    assert not (tmp_path / "x.plan").exists()
