"""Bodies of `vosc simulate` and `vosc plot` (cli.py stays a thin typer shell).

Each returns the process exit code: 0 ok; 2 bad input; 3 ran but failed. Messages go to
stderr (errors, progress) and stdout (the one-line result).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from vosc_mission.exit_codes import ExitCode

if TYPE_CHECKING:  # pragma: no cover
    from vosc_mission.sim.simulator import SimSummary

# what a simulation writes (sim/simulator.py write_run) and may replace in --out
SIMULATION_FILES = ("trajectory.csv", "obstacles.csv", "summary.json", "flight.mcap")
PROGRESS_AFTER_S = 1.0  # s of wall time before progress is shown (short runs stay silent)
PROGRESS_EVERY_S = 0.5  # s of wall time between progress lines


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return ExitCode.BAD_INPUT


class _Progress:
    """Prints 'simulate: 34% of the time budget (t = 12 s of 90 s)' lines on a stream."""

    def __init__(self, budget_s: float, stream: TextIO) -> None:
        self.budget = budget_s
        self.stream = stream
        self.start = time.monotonic()
        self.last = self.start
        self.shown = False
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, fraction: float) -> None:
        now = time.monotonic()
        if fraction >= 1.0:  # the end: finish a live tty line, the summary says the rest
            if self.shown and self.tty:
                self.stream.write("\n")
            return
        if now - self.start < PROGRESS_AFTER_S or now - self.last < PROGRESS_EVERY_S:
            return
        self.last, self.shown = now, True
        line = (
            f"simulate: {100 * fraction:3.0f}% of the time budget "
            f"(t = {fraction * self.budget:.0f} s of {self.budget:.0f} s, "
            f"wall {now - self.start:.1f} s)"
        )
        self.stream.write("\r" + line if self.tty else line + "\n")
        self.stream.flush()


def describe(summary: SimSummary, out_dir: Path | None) -> str:
    """One line: verdict, clearance, path, time, decision time."""
    if summary.success:
        verdict = "OK: goal reached, no contact"
    elif summary.contact:
        verdict = f"FAILED: contact at t = {summary.contact_t_s:.2f} s with {summary.contact_id}"
    elif summary.end_reason == "planner_done":
        verdict = f"FAILED: planner stopped {summary.final_distance_m:.2f} m from the goal"
    else:
        verdict = f"FAILED: time-out after {summary.flight_time_s:.1f} s, {summary.final_distance_m:.2f} m from the goal"
    clear = "n/a" if summary.min_clearance_m is None else f"{summary.min_clearance_m:.3f} m"
    where = f" | {out_dir}" if out_dir is not None else ""
    return (
        f"{summary.mission} [{summary.planner}] {verdict} | min clearance {clear} | "
        f"path {summary.path_length_m:.2f} m | flight {summary.flight_time_s:.2f} s | "
        f"plan p50 {summary.plan_ms_p50:.3f} ms p99 {summary.plan_ms_p99:.3f} ms{where}"
    )


def simulate_cmd(
    mission_path: Path,
    planner: str,
    out: Path | None,
    seed: int | None,
    rate: float,
    quiet: bool,
) -> int:
    """`vosc simulate`: 0 goal reached without contact, 3 ran but failed, 2 bad input."""
    from vosc_mission.mission import MissionError, load_mission
    from vosc_mission.planners import PlannerUnavailable, planner_class
    from vosc_mission.sim.simulator import run_simulation, time_budget

    if not rate > 0.0 or rate != rate or rate == float("inf"):
        return _fail(f"--rate: must be a positive number of Hz (got {rate})")
    try:
        mission = load_mission(mission_path)
    except MissionError as exc:
        return _fail(str(exc))
    try:
        world = mission.world(seed)
    except MissionError as exc:
        return _fail(str(exc))
    except ValueError as exc:  # a seed out of range
        return _fail(f"--seed: {exc}")
    try:
        planner_class(planner)
    except (ValueError, PlannerUnavailable) as exc:
        return _fail(f"--planner: {exc}")
    if out is not None:
        from vosc_mission.service.flightlog import existing_flight_log
        found = existing_flight_log(out, ignore=SIMULATION_FILES)
        if found is not None:  # a flight log: never overwrite it
            print(f"vosc simulate: --out: {out} holds a flight log ({found}); give another "
                  "directory (nothing was overwritten)", file=sys.stderr)
            return ExitCode.BAD_INPUT
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return _fail(f"--out: cannot create directory {out} ({exc.strerror or exc})")
    progress = None if quiet else _Progress(time_budget(mission), sys.stderr)
    summary = run_simulation(mission, planner, out_dir=out, seed=seed, rate_hz=rate,
                             progress=progress, world=world)
    print(describe(summary, out))
    return ExitCode.OK if summary.success else ExitCode.FAILED


def plot_cmd(run_dir: Path, mission_path: Path | None, scene: bool = False,
             at_s: float | None = None) -> int:
    """`vosc plot DIR`: writes DIR/trajectory_3d.png and DIR/velocity.png, with --scene also
    DIR/scene_3d.png from DIR/flight.mcap (vosc_mission.scene). 2 on bad input."""
    from vosc_mission.mission import MissionError, load_mission
    from vosc_mission.plots import plot_run
    from vosc_mission.sim.metrics import RunLogError

    route = None
    if mission_path is not None:
        try:
            route = load_mission(mission_path).route
        except MissionError as exc:
            return _fail(str(exc))
    if not run_dir.is_dir():
        return _fail(f"{run_dir}: not a directory")
    try:
        written = plot_run(run_dir, route=route)
    except RunLogError as exc:
        return _fail(str(exc))
    if scene:
        from vosc_mission.scene import render_scene

        if not (run_dir / "flight.mcap").is_file():
            return _fail(f"{run_dir}: no flight.mcap for --scene (runs before MCAP logs have none)")
        try:
            written.append(render_scene(run_dir / "flight.mcap", run_dir / "scene_3d.png",
                                        at_s, route))
        except RunLogError as exc:
            return _fail(str(exc))
    for path in written:
        print(path)
    return ExitCode.OK
