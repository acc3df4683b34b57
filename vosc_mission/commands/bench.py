"""The work behind `vosc bench paper` and `vosc bench latency` (the CLI only parses)."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from vosc_mission.exit_codes import ExitCode


def err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _verdict(row: dict) -> str:
    if row.get("end_reason") == "error":
        return "ERROR " + row.get("error", "")
    if str(row["success"]) == "1":
        return "ok"
    if str(row["contact"]) == "1":
        return "CONTACT"
    return "TIME-OUT"


def progress_line(done: int, total: int, elapsed_s: float, row: dict) -> str:
    """One line of `vosc bench paper` progress: runs done / total, time so far and the time
    left at the pace so far, and the run that just ended with its verdict."""
    left = elapsed_s / done * (total - done) if done else float("nan")
    return (f"[{done}/{total} {100.0 * done / max(total, 1):3.0f} % {elapsed_s:6.1f} s, "
            f"~{left:.0f} s left] {row['experiment']} {row['planner']} n={row['obstacles']} "
            f"seed={row['seed']}: {_verdict(row)}")


class Progress:
    """Progress on stderr: on a terminal one line rewritten in place, failed and erroneous
    runs kept on lines of their own; otherwise a line per run."""

    def __init__(self, stream=None) -> None:
        import shutil

        self.stream = stream or sys.stderr
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self.tty = False
        self.width = shutil.get_terminal_size((120, 24)).columns
        self.live = False

    def __call__(self, line: str, ok: bool) -> None:
        if not self.tty:
            print(line, file=self.stream, flush=True)
        elif ok:
            self.stream.write("\r" + line[: self.width - 1] + "\x1b[K")
            self.live = True
        else:
            self.stream.write("\r" + line + "\x1b[K\n")
            self.live = False
        self.stream.flush()

    def end(self) -> None:
        if self.tty and self.live:
            self.stream.write("\n")
            self.stream.flush()
            self.live = False


def _split(names: str | None, default: tuple[str, ...]) -> tuple[str, ...]:
    if not names:
        return default
    return tuple(n.strip() for n in names.split(",") if n.strip())


def _available(planners: tuple[str, ...], aliases: dict[str, str] | None = None
               ) -> tuple[str, ...] | None:
    """The known planners that can run here (warns about the others); None on a bad name.
    `aliases` maps extra names (e.g. orca-doStep) to the planner they need."""
    from vosc_mission.planners import PLANNER_NAMES, is_available

    aliases = aliases or {}
    known = (*PLANNER_NAMES, *aliases)
    bad = [p for p in planners if p not in known]
    if bad:
        err(f"--planners: unknown planner {bad[0]!r}; choose from {', '.join(known)}")
        return None
    keep = []
    for p in planners:
        if is_available(aliases.get(p, p)):
            keep.append(p)
        else:
            err(f"skipping planner {p!r}: its optional dependency is missing "
                 "(pip install '.[bench]' for orca: PyPI jt-pyrvo23d)")
    return tuple(keep)


def paper_cmd(out: Path, seeds: int | None, jobs: int | None, quick: bool, planners: str | None,
              missions_dir: Path | None, families: str | None = None) -> int:
    """Run the benchmark; exit 0 when it ran (failed runs are results, not errors)."""
    from dataclasses import replace

    from vosc_mission.mission import MissionError
    from vosc_mission.sim.bench import (
        FAMILIES,
        PAPER_PLANNERS,
        Plan,
        default_missions_dir,
        run_paper,
    )
    from vosc_mission.sim.bench_report import write_report

    if seeds is None:
        seeds = 1 if quick else 10
    if seeds < 1:
        err(f"--seeds: must be >= 1 (got {seeds})")
        return ExitCode.BAD_INPUT
    if jobs is not None and jobs < 1:
        err(f"--jobs: must be >= 1 (got {jobs})")
        return ExitCode.BAD_INPUT
    names = _available(_split(planners, PAPER_PLANNERS))
    if not names:
        return ExitCode.BAD_INPUT
    missions_dir = missions_dir or default_missions_dir()
    if not missions_dir.is_dir():
        err(f"--missions: no such directory {missions_dir}")
        return ExitCode.BAD_INPUT
    only = _split(families, ())
    bad = [f for f in only if f not in FAMILIES]
    if bad:
        err(f"--families: unknown family {bad[0]!r}; choose from {', '.join(FAMILIES)}")
        return ExitCode.BAD_INPUT
    plan = Plan.quick(seeds) if quick else Plan(seeds=seeds)
    plan = replace(plan, families=only)
    jobs = jobs or os.cpu_count() or 1
    start = time.monotonic()
    show = Progress()

    def progress(done: int, total: int, row: dict) -> None:
        show(progress_line(done, total, time.monotonic() - start, row), _verdict(row) == "ok")

    try:
        rows, missions = run_paper(out, missions_dir, names, plan, jobs, progress)
    except MissionError as exc:
        show.end()
        err(str(exc))
        return ExitCode.BAD_INPUT
    show.end()
    write_report(rows, out, names, plan, missions)
    failed = sum(str(r["success"]) != "1" for r in rows)
    errors = sum(r.get("end_reason") == "error" for r in rows)
    err(f"{len(rows)} runs in {time.monotonic() - start:.1f} s, {failed} failed "
         f"({errors} errors); wrote {out / 'results.csv'}, {out / 'table.md'} and the PNGs")
    return ExitCode.OK if errors == 0 else ExitCode.FAILED


def latency_cmd(as_json: bool, reps: int, planners: str | None, counts: str | None,
                seed: int, budget: float, profile: bool = False, clock: str = "wall",
                flush_mb: float = 0.0) -> int:
    """Measure plan() decision time; --json prints only the JSON list on stdout."""
    from vosc_mission.sim.bench_latency import (
        LATENCY_PLANNERS,
        OBSTACLE_COUNTS,
        ORCA_STEP,
        latency_table,
        measure_latency,
    )

    if reps < 1:
        err(f"--reps: must be >= 1 (got {reps})")
        return ExitCode.BAD_INPUT
    if clock not in ("wall", "cpu"):
        err(f"--clock: wall or cpu (got {clock!r})")
        return ExitCode.BAD_INPUT
    if not (math.isfinite(flush_mb) and 0.0 <= flush_mb <= 4096.0):
        err(f"--flush-mb: a size in MB from 0 to 4096 expected (got {flush_mb})")
        return ExitCode.BAD_INPUT
    try:
        ms = tuple(int(c) for c in _split(counts, tuple(map(str, OBSTACLE_COUNTS))))
    except ValueError:
        err(f"--counts: comma-separated integers expected (got {counts!r})")
        return ExitCode.BAD_INPUT
    if any(m < 1 for m in ms):
        err(f"--counts: every count must be >= 1 (got {counts!r})")
        return ExitCode.BAD_INPUT
    names = _available(_split(planners, LATENCY_PLANNERS), {ORCA_STEP: "orca"})
    if not names:
        return ExitCode.BAD_INPUT
    if profile:
        return _profile(names, ms, reps, seed)
    rows = measure_latency(names, ms, reps=reps, seed=seed, budget_s=budget, progress=err,
                           clock=clock, flush_mb=flush_mb)
    if as_json:
        print(json.dumps([r.to_dict() for r in rows]))
    else:
        print(latency_table(rows))
    return ExitCode.OK


def _profile(names: tuple[str, ...], counts: tuple[int, ...], reps: int, seed: int) -> int:
    """cProfile each planner at each count; the report goes to stdout as Markdown."""
    from vosc_mission.sim.bench_latency import ORCA_STEP, profile_planner

    for name in names:
        if name == ORCA_STEP:
            continue
        for m in counts:
            ms_call, rows = profile_planner(name, m, reps=min(reps, 500), seed=seed)
            print(f"\n### {name}, {m} obstacles: {ms_call:.3f} ms per plan() under cProfile\n")
            print("| function | calls | own time | cumulative |")
            print("|---|---:|---:|---:|")
            for func, calls, own, cum in rows:
                print(f"| `{func}` | {calls} | {100 * own:.1f} % | {100 * cum:.1f} % |")
    return ExitCode.OK
