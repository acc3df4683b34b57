"""`vosc bench sweep`: runs on a process pool or a Dask cluster, one row each, to Parquet.

A run is one (planner, family at a count, seed, parameter point); `run_task` flies it with
`bench.run_one` and returns its row (results.csv columns, typed, plus run_key, task_s and
the parameters). Rows are stored as they arrive (`sweep_store`), so a stopped sweep keeps
what it did and `resume=True` skips the stored run_keys. Engines:

- "local": a ProcessPoolExecutor of `jobs` processes (1 = in this process), one task per
  run; no dask import.
- "dask" (`sweep_dask`): a `dask.distributed` Client on `scheduler` (tcp://host:port), or
  on a LocalCluster of `jobs` single-threaded worker processes when none is given; a task
  flies a chunk of runs; a chunk lost with its worker is resubmitted (the scheduler's own
  re-run first, then up to `LOST_RETRIES` submissions of ours).

Every worker process readies the planner's kernels once, before its first run.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

from vosc_mission.sim.sweep_spec import SweepSpec
from vosc_mission.sim.sweep_tasks import (  # noqa: F401 - the sweep's public names
    LOST_RETRIES,
    Notify,
    SweepTask,
    iter_tasks,
    lost_row,
    ready_kernels,
    run_key,
    run_task,
)

ENGINES = ("local", "dask")
Progress = Callable[[int, int, dict], None]  # (done, total, row)


def _pool_worker_start() -> None:
    """A pool process leaves Ctrl-C to the parent (which stops the sweep in order) and
    readies the kernels."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    ready_kernels()


def iter_local(tasks: Iterable[SweepTask], out_root: str, jobs: int) -> Iterator[dict]:
    """Rows as they finish, from a process pool of `jobs` (in this process when 1)."""
    if jobs <= 1:
        for t in tasks:
            yield run_task(t, out_root)
        return
    it = iter(tasks)
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_pool_worker_start)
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


@dataclass(frozen=True)
class SweepOutcome:
    total: int  # runs of the spec
    skipped: int  # already stored (resume)
    ran: int  # rows added by this call
    failed: int  # rows added with success 0
    errors: int  # rows added with end_reason error
    elapsed_s: float  # wall time of this call's engine: start-up and runs
    tasks: int  # tasks the runs went in (the local engine: one per run; Dask: chunks)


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
    chunks = [0]  # tasks submitted (Dask: chunks of runs)
    start = time.monotonic()  # the engine's start-up counts in the sweep's time
    if client is not None or engine == "dask":
        from vosc_mission.sim.sweep_dask import dask_client, iter_dask, register_warm_kernel

        if client is None:
            own_client, own_cluster = dask_client(scheduler, jobs)
            client = own_client
        else:
            register_warm_kernel(client)

        def count(n: int) -> None:
            chunks[0] += 1

        rows = iter_dask(tasks, todo, str(out_dir), client, notify, on_chunk=count)
    else:
        rows = iter_local(tasks, str(out_dir), jobs)
    ran = failed = errors = 0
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
    return SweepOutcome(spec.total_runs, skipped, ran, failed, errors,
                        time.monotonic() - start, chunks[0] if chunks[0] else ran)
