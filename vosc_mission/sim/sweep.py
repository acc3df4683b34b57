"""`vosc bench sweep`: one task per run on a process pool or a Dask cluster, rows to Parquet.

A task is one (planner, family at a count, seed, parameter point); it flies the run with
`bench.run_one` and returns its row (results.csv columns, typed, plus run_key, task_s and
the parameters). Rows are stored as they arrive (`sweep_store`), so a stopped sweep keeps
what it did and `resume=True` skips the stored run_keys. Engines:

- "local": a ProcessPoolExecutor of `jobs` processes (1 = in this process); no dask import.
- "dask": a `dask.distributed` Client on `scheduler` (tcp://host:port), or on a LocalCluster
  of `jobs` single-threaded worker processes when none is given. Tasks are fed through
  `as_completed` with a bounded window; a task lost with its worker is resubmitted (the
  scheduler's own re-run first, then up to `LOST_RETRIES` submissions of ours).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from vosc_mission.mission import Mission
from vosc_mission.sim.sweep_spec import SweepSpec, apply_point

ENGINES = ("local", "dask")
LOST_RETRIES = 3  # resubmissions of a task whose worker died (KilledWorker, lost futures)
Progress = Callable[[int, int, dict], None]  # (done, total, row)
Notify = Callable[[str], None]  # one line for the user (worker lost, resubmitted...)


@dataclass(frozen=True)
class SweepTask:
    """One run: what the worker needs, the mission with seed and parameter point applied."""

    key: str
    experiment: str
    planner: str
    obstacles: int
    seed: int
    params: tuple[str, ...]
    point: tuple[float, ...]
    mission: Mission
    run_dir: str  # relative to the output directory; "" = keep no directory


def run_key(experiment: str, planner: str, obstacles: int, seed: int,
            params: tuple[str, ...], point: tuple[float, ...]) -> str:
    """The resume key: planner, family and count, seed, parameter point (exact floats)."""
    pt = ",".join(f"{k}={x!r}" for k, x in zip(params, point, strict=True))
    return f"{experiment}|{planner}|n{obstacles}|s{seed}|{pt}"


def iter_tasks(spec: SweepSpec, keep_runs: bool = False, skip: frozenset[str] | set[str] = frozenset()
               ) -> Iterator[SweepTask]:
    """Every run of the spec not in `skip`, seeds outermost (a stopped sweep has covered
    every parameter point with its first seeds)."""
    for i, seed in enumerate(spec.seeds):
        for sc in spec.scenarios:
            if not sc.seeded and i > 0:
                continue
            s = seed if sc.seeded else 0
            seeded = sc.mission.with_seed(s)
            for planner in spec.planners:
                for point in spec.points:
                    key = run_key(sc.experiment, planner, sc.obstacles, s, spec.params, point)
                    if key in skip:
                        continue
                    tag = "".join(f"-{k}{x:g}" for k, x in zip(spec.params, point, strict=True))
                    run_dir = (f"runs/{sc.experiment}/{planner}-n{sc.obstacles}-s{s}{tag}"
                               if keep_runs else "")
                    yield SweepTask(key, sc.experiment, planner, sc.obstacles, s, spec.params,
                                    point, apply_point(seeded, spec.params, point), run_dir)


def run_task(task: SweepTask, out_root: str) -> dict:
    """Fly one task; its typed row (never raises: a crash is a row with end_reason error)."""
    from vosc_mission.kernel_cache import configure
    from vosc_mission.sim.bench import RunSpec, run_one
    from vosc_mission.sim.sweep_store import typed

    configure()  # the per-user kernel cache, once per worker process
    t0 = time.perf_counter()
    row = run_one(RunSpec(task.experiment, task.planner, task.obstacles, task.seed,
                          task.mission, task.run_dir), out_root)
    out = typed(row)
    out.update(run_key=task.key, task_s=round(time.perf_counter() - t0, 6))
    out.update(zip(task.params, task.point, strict=True))
    return out


def lost_row(task: SweepTask, reason: str) -> dict:
    """The row of a task that could not be run at all (its workers kept dying)."""
    from vosc_mission.sim.bench import RESULT_COLUMNS

    row: dict = dict.fromkeys(RESULT_COLUMNS)
    row.update(experiment=task.experiment, planner=task.planner, obstacles=task.obstacles,
               seed=task.seed, success=0, contact=0, reached_goal=0, end_reason="error",
               run_dir=task.run_dir, error=reason[:300], run_key=task.key, task_s=None)
    row.update(zip(task.params, task.point, strict=True))
    return row


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the parent, which stops the sweep in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def iter_local(tasks: Iterable[SweepTask], out_root: str, jobs: int) -> Iterator[dict]:
    """Rows as they finish, from a process pool of `jobs` (in this process when 1)."""
    if jobs <= 1:
        for t in tasks:
            yield run_task(t, out_root)
        return
    it = iter(tasks)
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    try:
        inflight = set()
        for t in it:
            inflight.add(pool.submit(run_task, t, out_root))
            if len(inflight) >= 4 * jobs:
                break
        while inflight:
            done, inflight = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
                nxt = next(it, None)
                if nxt is not None:
                    inflight.add(pool.submit(run_task, nxt, out_root))
    finally:  # stopped early (Ctrl-C, consumer gone): drop the queued runs
        pool.shutdown(wait=True, cancel_futures=True)


def iter_dask(tasks: Iterable[SweepTask], out_root: str, client, notify: Notify | None = None,
              window: int | None = None) -> Iterator[dict]:
    """Rows as they finish on a dask.distributed `client` (as_completed, bounded window)."""
    from distributed import as_completed

    threads = sum(client.nthreads().values()) or 1
    window = window or max(32, 8 * threads)
    it = iter(tasks)
    ac = as_completed(with_results=False)
    inflight: dict = {}

    def submit(t: SweepTask, attempt: int) -> None:
        fut = client.submit(run_task, t, out_root, pure=False, retries=1)
        inflight[fut] = (t, attempt)
        ac.add(fut)

    for t in it:
        submit(t, 0)
        if len(inflight) >= window:
            break
    try:
        for fut in ac:
            t, attempt = inflight.pop(fut)
            if fut.status == "finished":
                row = fut.result()
            else:
                exc = fut.exception() if fut.status == "error" else None
                reason = f"{type(exc).__name__}: {exc}" if exc else f"future {fut.status}"
                if attempt < LOST_RETRIES:
                    if notify:
                        notify(f"run {t.key} lost ({reason}); resubmitted")
                    fut.release()
                    submit(t, attempt + 1)
                    continue
                row = lost_row(t, reason)
            fut.release()
            yield row
            nxt = next(it, None)
            if nxt is not None:
                submit(nxt, 0)
    finally:  # stopped early: release what is still queued on the cluster
        if inflight:
            client.cancel(list(inflight))


def dask_client(scheduler: str | None, jobs: int):
    """(client, cluster or None): a Client on `scheduler`, or on a new LocalCluster."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="20s"), None
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the workers:
    try:  # Ctrl-C reaches only this process, which closes the cluster in order
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, previous)
    return Client(cluster), cluster


@dataclass(frozen=True)
class SweepOutcome:
    total: int  # runs of the spec
    skipped: int  # already stored (resume)
    ran: int  # rows added by this call
    failed: int  # rows added with success 0
    errors: int  # rows added with end_reason error
    elapsed_s: float  # wall time of the runs of this call


def run_sweep(spec: SweepSpec, out_dir: Path, *, engine: str = "local", jobs: int | None = None,
              scheduler: str | None = None, keep_runs: bool = False, resume: bool = False,
              progress: Progress | None = None, notify: Notify | None = None, client=None,
              batch_rows: int = 500, batch_s: float = 10.0) -> SweepOutcome:
    """Run every run of `spec` not yet stored in out_dir/results; rows saved as they come.

    `client` (a distributed.Client) overrides engine/scheduler (tests, notebooks).
    Stopped by an exception (Ctrl-C), the rows received so far are flushed first.
    """
    from vosc_mission.sim.sweep_store import ParquetStore, finished_keys

    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    done_keys = finished_keys(out_dir) if resume else set()
    todo = sum(1 for _ in iter_tasks(spec, keep_runs, done_keys))
    skipped = spec.total_runs - todo
    store = ParquetStore(out_dir, spec.params, batch_rows, batch_s)
    jobs = jobs or os.cpu_count() or 1
    tasks = iter_tasks(spec, keep_runs, done_keys)
    own_client = own_cluster = None
    if client is not None:
        rows = iter_dask(tasks, str(out_dir), client, notify)
    elif engine == "dask":
        own_client, own_cluster = dask_client(scheduler, jobs)
        rows = iter_dask(tasks, str(out_dir), own_client, notify)
    else:
        rows = iter_local(tasks, str(out_dir), jobs)
    ran = failed = errors = 0
    start = time.monotonic()
    try:
        for row in rows:
            store.add(row)
            ran += 1
            failed += row.get("success") != 1
            errors += row.get("end_reason") == "error"
            if progress:
                progress(ran, todo, row)
    finally:
        rows.close()  # stops the engine: queued runs dropped, running ones finish or die
        store.flush()
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    return SweepOutcome(spec.total_runs, skipped, ran, failed, errors, time.monotonic() - start)
