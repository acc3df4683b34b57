"""`vosc bench fleet`: the antipodal swap and crossing streams, VOSC against ORCA.

Scenarios (built as fleet documents and validated by the fleet parser):
- swap-N: N vehicles start on a sphere of radius SWAP_RADIUS m about SWAP_CENTRE (a
  Fibonacci lattice whose axis points east, so N = 2 is a level head-on pair) and fly
  straight to the opposite point: every route passes through the centre at once;
- streams-K: two streams of K vehicles in trail STREAM_GAP m apart cross at right angles
  over the origin, the leaders at the crossing together.
Every vehicle: max_speed 4 m/s, max_accel 4 m/s^2, body radius 0.3 m, sensing range 15 m,
the default planner parameters. Planners: vosc (peers as cooperative obstacles,
fleet.reciprocity) and orca (RVO2-3D, the peers as its own reciprocal agents). One row per
(scenario, planner): success, vehicles at their goal, deadlocks, contacts, minimum
vehicle-vehicle clearance, path length / straight route (worst and mean), the fleet's
flight time and the wall time of the run. Runs are deterministic (no noise, no seed).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from vosc_mission.fleet.mission import FleetMission, fleet_from_dict
from vosc_mission.fleet.simulator import run_fleet

SWAP_RADIUS = 20.0  # m
SWAP_CENTRE = (0.0, 0.0, 30.0)  # m ENU: the lowest start stays 10 m up
SWAP_SIZES = (2, 4, 8, 16, 32)
STREAM_SIZES = (3, 5)  # vehicles per stream
STREAM_GAP = 4.0  # m between vehicles in trail
STREAM_LEG = 40.0  # m each vehicle flies
VEHICLE = {"max_speed": 4.0, "max_accel": 4.0, "body_radius": 0.3, "sensing_range": 15.0}
PLANNERS = ("vosc", "orca")
COLUMNS = ("scenario", "planner", "vehicles", "success", "reached", "deadlocks",
           "vehicle_contacts", "obstacle_contacts", "min_vehicle_clearance_m",
           "path_ratio_max", "path_ratio_mean", "flight_time_s", "wall_s")


def fibonacci_sphere(n: int) -> np.ndarray:
    """n unit vectors (n, 3) spread evenly over the sphere (golden-angle lattice), axis
    east: n = 2 gives +-east."""
    if n == 1:
        return np.array([[1.0, 0.0, 0.0]])
    i = np.arange(n)
    axial = 1.0 - 2.0 * i / (n - 1)  # from +1 to -1
    ring = np.sqrt(np.maximum(1.0 - axial * axial, 0.0))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.column_stack([axial, ring * np.cos(phi), ring * np.sin(phi)])


def swap_fleet(n: int, radius: float = SWAP_RADIUS, centre=SWAP_CENTRE) -> FleetMission:
    """The antipodal swap of n vehicles (module docstring)."""
    c = np.asarray(centre, float)
    starts = c + radius * fibonacci_sphere(n)
    goals = 2.0 * c - starts
    vehicles = [{"id": f"v{i:02d}", "vehicle": dict(VEHICLE),
                 "route": [starts[i].round(6).tolist(), goals[i].round(6).tolist()]}
                for i in range(n)]
    return fleet_from_dict({"name": f"swap-{n}", "frame": "local_enu", "vehicles": vehicles},
                           f"<swap-{n}>")


def streams_fleet(k: int, gap: float = STREAM_GAP, leg: float = STREAM_LEG,
                  altitude: float = 10.0) -> FleetMission:
    """Two streams of k vehicles crossing at right angles over the origin."""
    vehicles = []
    for name, axis in (("east", 0), ("north", 1)):
        for j in range(k):
            start, goal = np.zeros(3), np.zeros(3)
            start[axis], goal[axis] = -leg / 2 - gap * j, leg / 2 - gap * j
            start[2] = goal[2] = altitude
            vehicles.append({"id": f"{name}-{j + 1}", "vehicle": dict(VEHICLE),
                             "route": [start.tolist(), goal.tolist()]})
    return fleet_from_dict({"name": f"streams-{k}", "frame": "local_enu",
                            "vehicles": vehicles}, f"<streams-{k}>")


def scenarios(sizes: Sequence[int] = SWAP_SIZES,
              streams: Sequence[int] = STREAM_SIZES) -> list[FleetMission]:
    return [swap_fleet(n) for n in sizes] + [streams_fleet(k) for k in streams]


def run_one(fleet: FleetMission, planner: str, out_dir: Path | None = None) -> dict:
    """One row of the benchmark (COLUMNS)."""
    t0 = time.perf_counter()
    s = run_fleet(fleet, planner, out_dir=out_dir, mcap=False)
    return {
        "scenario": fleet.name, "planner": planner, "vehicles": s.vehicles,
        "success": s.success, "reached": s.reached, "deadlocks": s.deadlocks,
        "vehicle_contacts": s.vehicle_contacts, "obstacle_contacts": s.obstacle_contacts,
        "min_vehicle_clearance_m": s.min_vehicle_clearance_m,
        "path_ratio_max": s.path_ratio_max, "path_ratio_mean": s.path_ratio_mean,
        "flight_time_s": s.flight_time_s, "wall_s": time.perf_counter() - t0,
    }


def run_bench(out: Path, fleets: Sequence[FleetMission], planners: Sequence[str] = PLANNERS,
              keep_runs: bool = False,
              progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """Every fleet with every planner, in turn; writes out/results.csv and out/table.md
    (and out/<scenario>/<planner>/ run directories with keep_runs)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    total = len(fleets) * len(planners)
    for fleet in fleets:
        for planner in planners:
            run_dir = out / fleet.name / planner if keep_runs else None
            rows.append(run_one(fleet, planner, run_dir))
            if progress is not None:
                progress(len(rows), total, rows[-1])
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    (out / "table.md").write_text(table(rows))
    return rows


def _num(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def table(rows: Sequence[dict]) -> str:
    """Markdown table of the rows."""
    lines = ["| scenario | planner | success | at goal | deadlocks | contacts (pairs) "
             "| min clearance m | path / straight max (mean) | flight s | wall s |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['planner']} | {'yes' if r['success'] else 'no'} "
            f"| {r['reached']}/{r['vehicles']} | {r['deadlocks']} "
            f"| {r['vehicle_contacts'] + r['obstacle_contacts']} "
            f"| {_num(r['min_vehicle_clearance_m'])} "
            f"| {_num(r['path_ratio_max'], 3)} ({_num(r['path_ratio_mean'], 3)}) "
            f"| {_num(r['flight_time_s'], 1)} | {_num(r['wall_s'], 1)} |")
    return "\n".join(lines) + "\n"
