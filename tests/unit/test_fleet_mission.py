"""Fleet missions: parsing through the one mission parser, the fleet's own checks, the
one-line errors and `vosc validate` / `vosc simulate` / `vosc bench fleet` exit codes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from vosc_mission.cli import app
from vosc_mission.fleet.mission import (
    FleetMission,
    MissionError,
    fleet_from_dict,
    is_fleet_file,
    load_any,
    load_fleet,
)
from vosc_mission.mission import Mission

REPO = Path(__file__).resolve().parents[2]
VEH = {"max_speed": 4.0, "max_accel": 4.0, "body_radius": 0.3, "sensing_range": 15.0}


def doc(**extra) -> dict:
    d = {"name": "pair", "frame": "local_enu", "vehicles": [
        {"id": "a", "vehicle": dict(VEH), "route": [[0, -20, 10], [0, 20, 10]]},
        {"id": "b", "vehicle": dict(VEH), "route": [[0, 20, 10], [0, -20, 10]]}]}
    d.update(extra)
    return d


def error(d: dict) -> MissionError:
    with pytest.raises(MissionError) as info:
        fleet_from_dict(d, "f.yaml")
    assert "\n" not in str(info.value)
    return info.value


def test_a_fleet_is_its_vehicles_missions_with_the_shared_obstacles() -> None:
    d = doc(obstacles=[{"id": "o1", "position": [5, 0, 10], "radius": 1.0}],
            planner={"margin": 0.2}, reciprocity={"share": 0.6})
    d["vehicles"][1]["planner"] = {"margin": 0.4}
    fleet = fleet_from_dict(d, "f.yaml")
    assert fleet.ids == ("a", "b") and fleet.share == 0.6
    a, b = (v.mission for v in fleet.vehicles)
    assert np.array_equal(b.start, [0, 20, 10]) and np.array_equal(b.goal, [0, -20, 10])
    assert a.obstacles == b.obstacles and len(a.obstacles) == 1
    assert a.planner.margin == 0.2 and b.planner.margin == 0.4
    assert fleet.world().ids == ("o1",)


@pytest.mark.parametrize("change, field, words", [
    (lambda d: d["vehicles"][1].update(id="a"), "vehicles[1].id", "duplicate id 'a'"),
    (lambda d: d["vehicles"][1].update(id="no/slash"), "vehicles[1].id", "'no/slash'"),
    (lambda d: d["vehicles"][1].update(route=[[0, -19.5, 10], [5, 5, 5]]),
     "vehicles[1].route[0]", "overlaps the start of vehicles[0] 'a'"),
    (lambda d: d["vehicles"][1].update(route=[[9, 9, 9], [0, 20.2, 10]]),
     "vehicles[1].route[1]", "overlaps the goal of vehicles[0] 'a'"),
    (lambda d: d["vehicles"][1]["vehicle"].update(max_speed=-1),
     "vehicles[1].vehicle.max_speed", "-1"),
    (lambda d: d["vehicles"][0].update(route=[[0, 0, 0]]), "vehicles[0].route", "at least 2"),
    (lambda d: d["vehicles"][0].update(colour="red"), "vehicles[0].colour", "unknown key"),
    (lambda d: d["vehicles"][0].pop("vehicle"), "vehicles[0].vehicle", "missing"),
    (lambda d: d["vehicles"][1].update(planner={"risk": 7}), "vehicles[1].planner.risk", "7"),
    (lambda d: d.update(reciprocity={"share": 0}), "reciprocity.share", "got 0"),
    (lambda d: d.update(vehicles=[]), "vehicles", "non-empty"),
    (lambda d: d.update(vehicles=[d["vehicles"][0]] * 65), "vehicles", "too many"),
    (lambda d: d.update(vehicle=VEH), "vehicle", "unknown key"),
    (lambda d: d["vehicles"].append("c"), "vehicles[2]", "must be a mapping"),
    (lambda d: d.update(obstacles=[{"id": "b", "position": [50, 0, 0], "radius": 1}]),
     "vehicles[1].id", "also an obstacle"),
    (lambda d: d.update(obstacles=[{"id": "o", "position": [0, 20, 10], "radius": 1,
                                    "velocity": [1, 0, 0]}]),
     "obstacles[0].position", "vehicles[1], id 'b'"),
])
def test_refused_with_one_line_naming_file_field_and_value(change, field, words) -> None:
    d = doc()
    change(d)
    err = error(d)
    assert err.source == "f.yaml" and err.field == field, str(err)
    assert words in str(err)


def test_a_top_level_that_is_no_mapping_is_the_document() -> None:
    assert error(["vehicles"]).field == "<document>"  # type: ignore[arg-type]


def test_load_any_tells_single_missions_fleets_and_yaml_errors_apart(tmp_path: Path) -> None:
    single = load_any(REPO / "missions" / "cases" / "head_on.yaml")
    assert isinstance(single, Mission)
    fleet = load_any(REPO / "missions" / "fleet_swap_4.yaml")
    assert isinstance(fleet, FleetMission) and len(fleet.vehicles) == 4
    anchored = tmp_path / "anchor.yaml"  # the strict reader's refusals hold for fleets
    anchored.write_text("name: x\nframe: local_enu\nvehicles:\n  - &v {id: a}\n  - *v\n")
    with pytest.raises(MissionError, match="anchors are not allowed"):
        load_any(anchored)
    with pytest.raises(MissionError, match="not a fleet"):
        load_fleet(REPO / "missions" / "cases" / "head_on.yaml")
    assert is_fleet_file(REPO / "missions" / "fleet_crossing_streams.yaml")
    assert not is_fleet_file(REPO / "missions" / "cases" / "head_on.yaml")
    assert not is_fleet_file(tmp_path / "missing.yaml")


def test_shipped_fleet_missions_are_valid() -> None:
    paths = sorted((REPO / "missions").glob("fleet_*.yaml"))
    assert len(paths) >= 2
    for path in paths:
        assert isinstance(load_fleet(path), FleetMission)


def test_random_obstacles_keep_off_every_vehicles_start_and_goal() -> None:
    box = {"min": [-3, -25, 5], "max": [3, 25, 15]}
    fleet = fleet_from_dict(doc(random_obstacles={"count": 300, "seed": 1, "bounds": box,
                                                  "radius": 0.5, "speed": [0, 0]}), "f")
    world = fleet.world()
    assert 0 < len(world) <= 300
    for v in fleet.vehicles:
        for end in (v.mission.start, v.mission.goal):
            gap = np.linalg.norm(world.position - end, axis=1) - world.radius - 0.3
            assert gap.min() > 0.0


runner = CliRunner()


def test_cli_validate_exit_codes(tmp_path: Path) -> None:
    ok = runner.invoke(app, ["validate", str(REPO / "missions" / "fleet_swap_4.yaml")])
    assert ok.exit_code == 0 and "fleet of 4 vehicles" in ok.output
    bad = doc()
    bad["vehicles"][1]["id"] = "a"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 2
    assert f"{path}: vehicles[1].id: duplicate id 'a'" in res.output


def test_cli_simulate_and_bench_refuse_bad_input(tmp_path: Path) -> None:
    bad = doc()
    bad["vehicles"][0]["vehicle"]["sensing_range"] = "far"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    res = runner.invoke(app, ["simulate", str(path), "--out", str(tmp_path / "run")])
    assert res.exit_code == 2 and "vehicles[0].vehicle.sensing_range" in res.output
    good = REPO / "missions" / "fleet_swap_4.yaml"
    res = runner.invoke(app, ["simulate", str(good), "--planner", "nope"])
    assert res.exit_code == 2 and "--planner" in res.output
    res = runner.invoke(app, ["bench", "fleet", "--out", str(tmp_path / "b"), "--swap", "0"])
    assert res.exit_code == 2 and "--swap" in res.output
