"""Bodies of `vosc simulate FLEET.yaml` and `vosc bench fleet` (cli.py stays a shell).

Each returns the exit code: 0 ok; 2 bad input (one line on stderr); 3 ran but failed.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from vosc_mission.commands.bench import Progress as _Progress
from vosc_mission.commands.bench import _available, _split
from vosc_mission.commands.bench import err as _err
from vosc_mission.commands.simulate import SIMULATION_FILES, _fail
from vosc_mission.commands.simulate import _Progress as _SimProgress
from vosc_mission.exit_codes import ExitCode

EXIT_OK, EXIT_BAD_INPUT, EXIT_FAILED = ExitCode.OK, ExitCode.BAD_INPUT, ExitCode.FAILED


def describe_run(summary, out_dir: Path | None) -> str:
    """One line: verdict, vehicles at their goal, closest vehicle pair, worst path ratio."""
    if summary.success:
        verdict = "OK: every vehicle at its goal, no contact"
    else:
        parts = []
        if summary.vehicle_contacts:
            parts.append(f"{summary.vehicle_contacts} vehicle pair(s) in contact")
        if summary.obstacle_contacts:
            parts.append(f"{summary.obstacle_contacts} vehicle(s) touched an obstacle")
        if summary.reached < summary.vehicles:
            parts.append(f"{summary.vehicles - summary.reached} not at the goal "
                         f"({summary.deadlocks} deadlocked)")
        verdict = "FAILED: " + ", ".join(parts)
    gap = summary.min_vehicle_clearance_m
    pair = "" if summary.min_vehicle_clearance_pair is None else (
        " (" + " and ".join(summary.min_vehicle_clearance_pair) + ")")
    clear = "n/a" if gap is None else f"{gap:.3f} m{pair}"
    where = f" | {out_dir}" if out_dir is not None else ""
    return (f"{summary.mission} [{summary.planner}, {summary.vehicles} vehicles, share "
            f"{summary.share:g}] {verdict} | at goal {summary.reached}/{summary.vehicles} | "
            f"min vehicle clearance {clear} | path/straight max {summary.path_ratio_max:.3f} "
            f"mean {summary.path_ratio_mean:.3f} | flight {summary.flight_time_s:.2f} s{where}")


def simulate_fleet_cmd(mission_path: Path, planner: str, out: Path | None, seed: int | None,
                       rate: float, quiet: bool) -> int:
    """`vosc simulate FLEET.yaml`: 0 every vehicle at its goal without contact, 3 failed,
    2 bad input."""
    from vosc_mission.fleet.mission import MissionError, load_fleet
    from vosc_mission.fleet.simulator import run_fleet
    from vosc_mission.sim.simulator import time_budget

    if not rate > 0.0 or rate != rate or rate == float("inf"):
        return _fail(f"--rate: must be a positive number of Hz (got {rate})")
    try:
        fleet = load_fleet(mission_path)
        world = fleet.world(seed)
    except MissionError as exc:
        return _fail(str(exc))
    except ValueError as exc:  # a seed out of range
        return _fail(f"--seed: {exc}")
    problem = _planner_problem(planner) or _out_problem(out)
    if problem:
        return _fail(problem)
    budget = max(time_budget(v.mission) for v in fleet.vehicles)
    progress = None if quiet else _SimProgress(budget, sys.stderr)
    summary = run_fleet(fleet, planner, out_dir=out, seed=seed, rate_hz=rate,
                        progress=progress, world=world)
    print(describe_run(summary, out))
    return EXIT_OK if summary.success else EXIT_FAILED


def _planner_problem(name: str) -> str | None:
    """Why planner `name` cannot run here (None: it can)."""
    from vosc_mission.planners import PlannerUnavailable, planner_class

    try:
        planner_class(name)
    except (ValueError, PlannerUnavailable) as exc:
        return f"--planner: {exc}"
    return None


def _out_problem(out: Path | None) -> str | None:
    """Why the output directory cannot be made or must not be written (None: made, or
    none asked for): a flight log there is never overwritten."""
    from vosc_mission.service.flightlog import existing_flight_log

    if out is not None:
        found = existing_flight_log(out, ignore=SIMULATION_FILES)
        if found is not None:
            return (f"--out: {out} holds a flight log ({found}); give another directory "
                    "(nothing was overwritten)")
    try:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"--out: cannot create directory {out} ({exc.strerror or exc})"
    return None


def _sizes(text: str | None, default: tuple[int, ...], option: str) -> tuple[int, ...] | None:
    if text is None:
        return default
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        sizes = ()
    if not sizes or any(not 1 <= s <= 64 for s in sizes):
        _err(f"{option}: must be comma-separated vehicle counts in [1, 64] (got {text!r})")
        return None
    return sizes


def bench_fleet_cmd(out: Path, swaps: str | None, streams: str | None, planners: str | None,
                    keep_runs: bool, rotations: int = 0, rooms: int = 0) -> int:
    """`vosc bench fleet`: every scenario with every planner; 0 ran, 2 bad input."""
    from vosc_mission.fleet import bench

    swap_sizes = _sizes(swaps, bench.SWAP_SIZES, "--swap")
    stream_sizes = _sizes(streams, bench.STREAM_SIZES, "--streams")
    if swap_sizes is None or stream_sizes is None:
        return EXIT_BAD_INPUT
    if any(2 * k > 64 for k in stream_sizes):
        _err(f"--streams: at most 32 vehicles per stream (got {streams!r})")
        return EXIT_BAD_INPUT
    if not 0 <= rotations <= 1000:
        _err(f"--rotations: must be in [0, 1000] (got {rotations})")
        return EXIT_BAD_INPUT
    if not 0 <= rooms <= 1000:
        _err(f"--rooms: must be in [0, 1000] (got {rooms})")
        return EXIT_BAD_INPUT
    labels = _split(planners, bench.PLANNERS)
    try:
        specs = [bench.planner_spec(p) for p in labels]
    except ValueError:
        _err(f"--planners: a share after ':' must be a number (got {planners!r})")
        return EXIT_BAD_INPUT
    if any(s is not None and not 0.0 < s <= 1.0 for _, s in specs):
        _err(f"--planners: a share after ':' must be in (0, 1] (got {planners!r})")
        return EXIT_BAD_INPUT
    names = _available(tuple(dict.fromkeys(n for n, _ in specs)))
    if not names:
        return EXIT_BAD_INPUT
    labels = tuple(p for p, (n, _) in zip(labels, specs, strict=True) if n in names)
    problem = _out_problem(out)
    if problem:
        _err(problem)
        return EXIT_BAD_INPUT
    fleets = bench.scenarios(swap_sizes, stream_sizes, rotations, rooms)
    show = _Progress()
    start = time.monotonic()

    def progress(done: int, total: int, row: dict) -> None:
        verdict = "ok" if row["success"] else (
            "CONTACT" if row["vehicle_contacts"] + row["obstacle_contacts"] else "NOT AT GOAL")
        show(f"[{done}/{total} {time.monotonic() - start:6.1f} s] {row['scenario']} "
             f"{row['planner']}: {verdict}", row["success"])

    rows = bench.run_bench(out, fleets, labels, keep_runs, progress)
    show.end()
    print(bench.table(rows), end="")
    _err(f"{len(rows)} runs in {time.monotonic() - start:.1f} s; wrote {out / 'results.csv'} "
         f"and {out / 'table.md'}")
    return EXIT_OK
