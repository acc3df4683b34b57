"""The work behind `vosc bench sweep` (the CLI only parses): checks, progress, report."""

from __future__ import annotations

import importlib.util
import os
import time
from pathlib import Path

from vosc_mission.commands.bench import Progress, err
from vosc_mission.exit_codes import ExitCode

NON_TTY_EVERY_S = 5.0  # s between progress lines when stderr is not a terminal


def sweep_line(done: int, total: int, elapsed_s: float, failed: int, errors: int,
               row: dict) -> str:
    """One progress line: runs done / total, rate (runs/s), time left, failures, last run."""
    rate = done / elapsed_s if elapsed_s > 0 else float("nan")
    left = (total - done) / rate if rate > 0 else float("nan")
    verdict = ("ok" if row.get("success") == 1 else
               "ERROR" if row.get("end_reason") == "error" else
               "CONTACT" if row.get("contact") == 1 else "TIME-OUT")
    return (f"[{done}/{total} {100.0 * done / max(total, 1):3.0f} % {elapsed_s:6.1f} s, "
            f"{rate:5.1f} runs/s, ~{left:.0f} s left, {failed} failed, {errors} errors] "
            f"{row['run_key']}: {verdict}")


def sweep_cmd(spec_path: Path, out: Path, engine: str, scheduler: str | None,
              jobs: int | None, keep_runs: bool, resume: bool,
              missions_dir: Path | None) -> int:
    """Run a sweep; exit 0 ran, 2 bad input, 3 some runs crashed, 130 stopped."""
    from vosc_mission.mission import MissionError
    from vosc_mission.planners import is_available
    from vosc_mission.sim.sweep import ENGINES, run_sweep
    from vosc_mission.sim.sweep_spec import load_spec
    from vosc_mission.sim.sweep_store import finished_keys

    if engine not in ENGINES:
        err(f"--engine: local or dask (got {engine!r})")
        return ExitCode.BAD_INPUT
    if scheduler and engine != "dask":
        err("--scheduler: only with --engine dask")
        return ExitCode.BAD_INPUT
    if jobs is not None and jobs < 1:
        err(f"--jobs: must be >= 1 (got {jobs})")
        return ExitCode.BAD_INPUT
    for mod in ("pyarrow", "distributed") if engine == "dask" else ("pyarrow",):
        if importlib.util.find_spec(mod) is None:
            err(f"--engine {engine}: needs the Python module {mod!r}: "
                 "pip install 'vosc-mission[sweep]'")
            return ExitCode.BAD_INPUT
    try:
        spec = load_spec(spec_path, missions_dir)
    except MissionError as exc:
        err(str(exc))
        return ExitCode.BAD_INPUT
    for i, p in enumerate(spec.planners):
        if not is_available(p):
            err(f"{spec.source}: planners[{i}]: {p!r} needs an optional dependency that is "
                 "not installed (pip install '.[bench]' for orca)")
            return ExitCode.BAD_INPUT
    if out.exists() and not out.is_dir():
        err(f"--out: {out} is not a directory")
        return ExitCode.BAD_INPUT
    stored = len(finished_keys(out)) if (out / "results").is_dir() else 0
    if stored and not resume:
        err(f"--out: {out / 'results'} already holds {stored} runs: --resume to continue "
             "that sweep, or choose another directory")
        return ExitCode.BAD_INPUT

    show = Progress()
    start = time.monotonic()
    state = {"failed": 0, "errors": 0, "last": 0.0}

    def progress(done: int, total: int, row: dict) -> None:
        state["failed"] += row.get("success") != 1
        state["errors"] += row.get("end_reason") == "error"
        now = time.monotonic() - start
        line = sweep_line(done, total, now, state["failed"], state["errors"], row)
        if row.get("end_reason") == "error":
            show(line + " " + str(row.get("error") or ""), False)
        elif show.tty or done == total or now - state["last"] >= NON_TTY_EVERY_S:
            show(line, True)
            state["last"] = now

    def notify(msg: str) -> None:
        show(msg, False)

    jobs_n = jobs or os.cpu_count() or 1
    where = scheduler or (f"a LocalCluster of {jobs_n} workers" if engine == "dask"
                          else f"{jobs_n} local processes")
    err(f"{spec.source}: {spec.total_runs} runs ({len(spec.points)} parameter points), "
         f"engine {engine} on {where}")
    try:
        res = run_sweep(spec, out, engine=engine, jobs=jobs, scheduler=scheduler,
                        keep_runs=keep_runs, resume=resume, progress=progress, notify=notify)
    except KeyboardInterrupt:
        show.end()
        written = write_report(spec, out)
        err(f"stopped after {time.monotonic() - start:.1f} s: {len(finished_keys(out))} runs "
             f"kept in {out / 'results'} (report of those: {', '.join(map(str, written))}); "
             "the same command with --resume continues")
        return ExitCode.STOPPED
    except OSError as exc:  # scheduler unreachable, disk full...
        show.end()
        err(f"sweep failed: {type(exc).__name__}: {exc}")
        return ExitCode.FAILED
    show.end()
    written = write_report(spec, out)
    rate = res.ran / res.elapsed_s if res.elapsed_s > 0 else float("nan")
    err(f"{res.ran} runs in {res.elapsed_s:.1f} s ({rate:.1f} runs/s, {res.tasks} tasks), "
         f"{res.skipped} "
         f"already stored, {res.failed} failed ({res.errors} errors); wrote "
         f"{out / 'results'}/, " + ", ".join(str(p) for p in written))
    return ExitCode.OK if res.errors == 0 else ExitCode.FAILED


def write_report(spec, out: Path) -> list[Path]:
    """summary.md and sweep_<param>.png from every stored row."""
    from vosc_mission.sim.sweep_report import plots, summary
    from vosc_mission.sim.sweep_store import read_rows

    rows = read_rows(out)
    path = out / "summary.md"
    path.write_text(summary(rows, spec.params, title=f"Sweep {spec.name} ({spec.source})"))
    return [path, *plots(rows, spec.params, out, spec.mode)]
