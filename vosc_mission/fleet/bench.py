"""`vosc bench fleet`: the antipodal swap and crossing streams, VOSC against ORCA.

Scenarios (built as fleet documents and validated by the fleet parser):
- swap-N: N vehicles start on a sphere of radius SWAP_RADIUS m about SWAP_CENTRE (a
  Fibonacci lattice whose axis points east, so N = 2 is a level head-on pair) and fly
  straight to the opposite point: every route passes through the centre at once;
- swap-N rotated: the same with the lattice turned by a random rotation (seeded 0, 1,
  ...; `rotations` per size): the nominal lattice is one configuration out of many;
- streams-K: two streams of K vehicles in trail STREAM_GAP m apart cross at right angles
  over the origin, the leaders at the crossing together;
- room-4: four vehicles cross the paper's indoor room (10 x 10 x 3 m, geofenced) from its
  corners to the opposite ones, through its centre together, among its 8 random moving
  spheres (r 0.4 m, 0.2-1.0 m/s; one seed per run, 0, 1, ...) with the paper's indoor
  vehicle (ROOM_VEHICLE: 2 m/s, 6 m/s^2, body 0.2 m, sensing 2 m).
Every swap and stream vehicle: max_speed 4 m/s, max_accel 4 m/s^2, body radius 0.3 m,
sensing range 15 m, the default planner parameters. Planners: vosc (peers as cooperative obstacles,
fleet.reciprocity; "vosc:S" takes share S instead of the mission's 1/2) and orca
(RVO2-3D, the peers as its own reciprocal agents). results.csv has one row per run; the
table one per (scenario family, planner): runs that succeeded, vehicles at their goal,
deadlocks, contacts, minimum vehicle-vehicle clearance, path length / straight route
(worst vehicle and mean), the fleet's flight time (longest) and the wall time of the
runs. Runs are deterministic (no noise).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vosc_mission.fleet.mission import FleetMission, fleet_from_dict
from vosc_mission.fleet.simulator import run_fleet

SWAP_RADIUS = 20.0  # m
SWAP_CENTRE = (0.0, 0.0, 30.0)  # m ENU: the lowest start stays 10 m up
SWAP_SIZES = (2, 4, 8, 16, 32)
STREAM_SIZES = (3, 5)  # vehicles per stream
STREAM_GAP = 4.0  # m between vehicles in trail
STREAM_LEG = 40.0  # m each vehicle flies
VEHICLE = {"max_speed": 4.0, "max_accel": 4.0, "body_radius": 0.3, "sensing_range": 15.0}
ROOM = ((0.0, 0.0, 0.0), (10.0, 10.0, 3.0))  # m, the paper's indoor room (ENU corners)
ROOM_VEHICLE = {"max_speed": 2.0, "max_accel": 6.0, "body_radius": 0.2, "sensing_range": 2.0}
ROOM_CORNERS = ((0.8, 0.8, 1.0), (9.2, 0.8, 1.6), (9.2, 9.2, 1.0), (0.8, 9.2, 1.6))  # m
ROOM_OBSTACLES = {"count": 8, "radius": 0.4, "speed": [0.2, 1.0]}  # as the paper's room
PLANNERS = ("vosc", "orca")
COLUMNS = ("scenario", "family", "planner", "vehicles", "success", "reached", "deadlocks",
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


def swap_fleet(n: int, radius: float = SWAP_RADIUS, centre=SWAP_CENTRE,
               rotation: int | None = None) -> FleetMission:
    """The antipodal swap of n vehicles (module docstring); `rotation` seeds a random
    rotation of the lattice (None: the nominal one)."""
    c = np.asarray(centre, float)
    unit = fibonacci_sphere(n)
    if rotation is not None:
        unit = unit @ Rotation.random(random_state=rotation).as_matrix().T
    starts = c + radius * unit
    goals = 2.0 * c - starts
    vehicles = [{"id": f"v{i:02d}", "vehicle": dict(VEHICLE),
                 "route": [starts[i].round(6).tolist(), goals[i].round(6).tolist()]}
                for i in range(n)]
    name = f"swap-{n}" if rotation is None else f"swap-{n}-r{rotation}"
    return fleet_from_dict({"name": name, "frame": "local_enu", "vehicles": vehicles},
                           f"<{name}>")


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


def room_fleet(seed: int) -> FleetMission:
    """Four vehicles from the room's corners to the opposite ones (heights swapped, so the
    routes cross the centre at different heights), among the room's random spheres."""
    vehicles = [{"id": f"c{i + 1}", "vehicle": dict(ROOM_VEHICLE),
                 "route": [list(c), [10.0 - c[0], 10.0 - c[1], 2.6 - c[2]]]}
                for i, c in enumerate(ROOM_CORNERS)]
    lo, hi = ROOM
    doc = {"name": f"room-4-s{seed}", "frame": "local_enu", "vehicles": vehicles,
           "random_obstacles": {**ROOM_OBSTACLES, "seed": seed,
                                "bounds": {"min": list(lo), "max": list(hi)}},
           "planner": {"spacing": 1.0}, "geofence": {"min": list(lo), "max": list(hi)}}
    return fleet_from_dict(doc, f"<room-4-s{seed}>")


def scenarios(sizes: Sequence[int] = SWAP_SIZES, streams: Sequence[int] = STREAM_SIZES,
              rotations: int = 0, rooms: int = 0) -> list[tuple[str, FleetMission]]:
    """(family, fleet) of every run: each swap size nominal and `rotations` times rotated,
    the streams, then `rooms` seeds of the room."""
    out = []
    for n in sizes:
        out.append((f"swap-{n}", swap_fleet(n)))
        out += [(f"swap-{n} rotated", swap_fleet(n, rotation=r)) for r in range(rotations)]
    out += [(f"streams-{k}", streams_fleet(k)) for k in streams]
    return out + [("room-4", room_fleet(seed)) for seed in range(rooms)]


def planner_spec(label: str) -> tuple[str, float | None]:
    """("vosc", 0.75) for "vosc:0.75"; (name, None) for a plain planner name."""
    name, _, share = label.partition(":")
    return name, (float(share) if share else None)


def run_one(fleet: FleetMission, planner: str, out_dir: Path | None = None,
            family: str | None = None) -> dict:
    """One row of the benchmark (COLUMNS); planner as planner_spec reads it."""
    name, share = planner_spec(planner)
    t0 = time.perf_counter()
    s = run_fleet(fleet, name, out_dir=out_dir, mcap=False, share=share)
    return {
        "scenario": fleet.name, "family": family or fleet.name, "planner": planner,
        "vehicles": s.vehicles,
        "success": s.success, "reached": s.reached, "deadlocks": s.deadlocks,
        "vehicle_contacts": s.vehicle_contacts, "obstacle_contacts": s.obstacle_contacts,
        "min_vehicle_clearance_m": s.min_vehicle_clearance_m,
        "path_ratio_max": s.path_ratio_max, "path_ratio_mean": s.path_ratio_mean,
        "flight_time_s": s.flight_time_s, "wall_s": time.perf_counter() - t0,
    }


def run_bench(out: Path, fleets: Sequence[tuple[str, FleetMission]], planners: Sequence[str] = PLANNERS,
              keep_runs: bool = False,
              progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """Every fleet with every planner, in turn; writes out/results.csv and out/table.md
    (and out/<scenario>/<planner>/ run directories with keep_runs)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    total = len(fleets) * len(planners)
    for family, fleet in fleets:
        for planner in planners:
            run_dir = out / fleet.name / planner.replace(":", "-") if keep_runs else None
            rows.append(run_one(fleet, planner, run_dir, family))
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
    """Markdown table, one line per (family, planner) in the order first run: runs
    succeeded / runs, vehicles at goal, deadlocks and contacts summed, the smallest
    clearance, the worst and the mean path ratio, the longest flight, the total wall time."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["family"], r["planner"]), []).append(r)
    lines = ["| scenario | planner | success | at goal | deadlocks | contacts | "
             "min clearance m | path / straight max (mean) | flight s | wall s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for (family, planner), rs in groups.items():
        gaps = [r["min_vehicle_clearance_m"] for r in rs if r["min_vehicle_clearance_m"] is not None]
        lines.append(
            f"| {family} | {planner} | {sum(bool(r['success']) for r in rs)}/{len(rs)} "
            f"| {sum(r['reached'] for r in rs)}/{sum(r['vehicles'] for r in rs)} "
            f"| {sum(r['deadlocks'] for r in rs)} "
            f"| {sum(r['vehicle_contacts'] + r['obstacle_contacts'] for r in rs)} "
            f"| {_num(min(gaps) if gaps else None)} "
            f"| {_num(max(r['path_ratio_max'] for r in rs), 3)} "
            f"({_num(float(np.mean([r['path_ratio_mean'] for r in rs])), 3)}) "
            f"| {_num(max(r['flight_time_s'] for r in rs), 1)} "
            f"| {_num(sum(r['wall_s'] for r in rs), 1)} |")
    return "\n".join(lines) + "\n"
