"""Closed-loop fleets: the 2- and 4-vehicle antipodal swap with reciprocal VOSC, the run
directory, a fleet of one against the single-vehicle simulator, and exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from vosc_mission.cli import app
from vosc_mission.fleet.bench import fibonacci_sphere, swap_fleet
from vosc_mission.fleet.mission import fleet_from_dict, load_fleet
from vosc_mission.fleet.simulator import run_fleet
from vosc_mission.sim.metrics import read_trajectory
from vosc_mission.sim.simulator import TRAJECTORY_HEADER, run_simulation

REPO = Path(__file__).resolve().parents[2]


def _pair_distance_min(out: Path, ids: tuple[str, ...]) -> float:
    """Smallest centre distance (m) between any two vehicles, from the trajectory files."""
    pos = np.stack([read_trajectory(out / i / "trajectory.csv").position for i in ids], axis=1)
    d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    d[:, np.arange(len(ids)), np.arange(len(ids))] = np.inf
    return float(d.min())


@pytest.mark.parametrize("n", [2, 4])
def test_antipodal_swap_reaches_every_goal_without_contact(n: int, tmp_path: Path) -> None:
    fleet = swap_fleet(n)
    s = run_fleet(fleet, "vosc", out_dir=tmp_path, mcap=False)
    assert s.success and s.reached == n and s.deadlocks == 0 and not s.contact
    assert s.min_vehicle_clearance_m > 0.0
    assert s.path_ratio_max <= 1.15
    # the summary's clearance is what the files say (centres minus both body radii)
    assert _pair_distance_min(tmp_path, fleet.ids) - 0.6 >= s.min_vehicle_clearance_m - 1e-6
    for vid in fleet.ids:
        row = s.per_vehicle[vid]
        goal = fleet.vehicles[fleet.ids.index(vid)].mission.goal
        traj = read_trajectory(tmp_path / vid / "trajectory.csv")
        assert np.linalg.norm(traj.position[-1] - goal) <= 0.3 + 1e-9
        assert row["end_reason"] == "goal"
        header = (tmp_path / vid / "trajectory.csv").read_text().splitlines()[0]
        assert header == TRAJECTORY_HEADER
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["success"] and set(data["per_vehicle"]) == set(fleet.ids)
    assert (tmp_path / "obstacles.csv").read_text().startswith("t,id,x,y,z,radius")


def test_head_on_pair_passes_on_opposite_sides(tmp_path: Path) -> None:
    """Two vehicles on one line: each turns to its own right (they pass on opposite world
    sides), neither climbs away, neither stops."""
    fleet = swap_fleet(2)  # along east, same altitude
    run_fleet(fleet, "vosc", out_dir=tmp_path, mcap=False)
    a, b = (read_trajectory(tmp_path / i / "trajectory.csv").position for i in fleet.ids)
    mid_a, mid_b = a[np.argmin(np.abs(a[:, 0]))], b[np.argmin(np.abs(b[:, 0]))]
    # a flies west (from +x): its right is north; b flies east: its right is south
    assert mid_a[1] > 0.05 and mid_b[1] < -0.05
    assert abs(mid_a[2] - 30.0) < 0.05 and abs(mid_b[2] - 30.0) < 0.05


def test_without_avoidance_the_swap_collides() -> None:
    s = run_fleet(swap_fleet(2), "bspline", mcap=False)
    assert not s.success and s.vehicle_contacts == 1 and s.min_vehicle_clearance_m < 0.0


def test_fleet_of_one_flies_as_the_single_vehicle_simulator() -> None:
    d = {"name": "one", "frame": "local_enu", "vehicles": [{
        "id": "solo", "vehicle": {"max_speed": 5.0, "max_accel": 5.0, "body_radius": 0.3,
                                  "sensing_range": 15.0},
        "route": [[0, 0, 10], [60, 0, 10]]}],
        "obstacles": [{"id": "o", "position": [40, 0, 10], "velocity": [-2, 0, 0],
                       "radius": 1.5}]}
    fleet = fleet_from_dict(d, "<one>")
    s = run_fleet(fleet, "vosc", mcap=False)
    single = run_simulation(fleet.vehicles[0].mission, "vosc", mcap=False)
    row = s.per_vehicle["solo"]
    assert row["steps"] == single.steps
    assert row["path_length_m"] == pytest.approx(single.path_length_m, abs=1e-9)
    assert row["min_clearance_m"] == pytest.approx(single.min_clearance_m, abs=1e-9)


def test_fibonacci_starts_are_spread_and_antipodal_goals_distinct() -> None:
    pts = fibonacci_sphere(16)
    assert np.allclose(np.linalg.norm(pts, axis=1), 1.0)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + 10 * np.eye(16)
    assert d.min() > 0.5  # no two starts within 10 m on the 20 m sphere
    assert np.allclose(fibonacci_sphere(2), [[1, 0, 0], [-1, 0, 0]])


def test_cli_simulate_fleet_exit_codes(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", str(REPO / "missions" / "fleet_swap_4.yaml"),
                              "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "OK: every vehicle at its goal" in res.output
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["a", "b", "c", "d"]
    assert (out / "a" / "flight.mcap").is_file()
    res = runner.invoke(app, ["simulate", str(REPO / "missions" / "fleet_swap_4.yaml"),
                              "--planner", "bspline", "--quiet"])
    assert res.exit_code == 3 and "in contact" in res.output
    assert load_fleet(REPO / "missions" / "fleet_swap_4.yaml").share == 0.5


def test_bench_writes_one_row_per_run_and_a_line_per_family(tmp_path: Path) -> None:
    from vosc_mission.fleet.bench import run_bench, scenarios

    rows = run_bench(tmp_path, scenarios((2,), (), rotations=1), ("vosc", "vosc:0.75"))
    assert [(r["family"], r["planner"]) for r in rows] == [
        ("swap-2", "vosc"), ("swap-2", "vosc:0.75"),
        ("swap-2 rotated", "vosc"), ("swap-2 rotated", "vosc:0.75")]
    assert all(r["success"] for r in rows)
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 5
    table = (tmp_path / "table.md").read_text()
    assert "| swap-2 rotated | vosc:0.75 | 1/1 | 2/2 | 0 | 0 |" in table


def test_the_room_family_crosses_the_paper_room_among_its_moving_spheres() -> None:
    """Four vehicles corner to corner inside the geofenced room, 8 random moving spheres a
    seed each; flown, every vehicle reaches its goal with no contact of any kind."""
    from vosc_mission.fleet.bench import ROOM, run_one, scenarios

    rooms = [f for fam, f in scenarios((), (), rooms=2) if fam == "room-4"]
    assert [f.name for f in rooms] == ["room-4-s0", "room-4-s1"]
    lo, hi = (np.array(c) for c in ROOM)
    for f in rooms:
        world = f.world()
        assert len(f.vehicles) == 4 and 5 <= len(world) <= 8  # none drawn on a start or goal
        for v in f.vehicles:
            r = np.asarray(v.mission.route)
            assert np.all(r >= lo) and np.all(r <= hi) and v.mission.geofence is not None
    starts = [tuple(v.mission.route[0]) for v in rooms[0].vehicles]
    assert starts == [tuple(v.mission.route[0]) for v in rooms[1].vehicles]
    a, b = (r.world().at(0.0).position for r in rooms)  # a seed each: other spheres
    assert a.shape != b.shape or not np.allclose(a, b)
    row = run_one(rooms[0], "vosc")
    assert row["success"] and row["reached"] == 4, row
    assert row["vehicle_contacts"] == 0 and row["obstacle_contacts"] == 0


def test_no_local_replanning_around_a_threatening_peer() -> None:
    """The fleet planner's replanning hook is really reached (a rename in the core would
    silently bring the local splines around peers back) and really skips."""
    from vosc_mission.fleet.planner import CooperativeVoscPlanner

    fleet = swap_fleet(4)
    made: list[CooperativeVoscPlanner] = []

    def factory(m):
        made.append(CooperativeVoscPlanner(m.route, m.vehicle, m.planner, m.waypoints,
                                           fleet.ids))
        return made[-1]

    assert run_fleet(fleet, factory, mcap=False, reciprocal=True).success
    assert all(p.peer_replans_skipped > 0 and p.replans == 0 for p in made)
