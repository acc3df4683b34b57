"""The Dask engine of `vosc bench sweep`: chunks of runs on `dask.distributed` workers.

Measured on the 2-core development VM (docs/benchmarks.md): a Dask task costs about 7 ms
of CPU outside the run (client and scheduler ~4 ms, worker ~3 ms), 7-9 % of a 90 ms room
run, on the same cores as the runs when the cluster is local; the worker's statistical
profiler (a thread sampling the task's stack every 10 ms) adds ~7 % inside the run. So:

- a task flies a chunk of runs (`chunk_size`: enough runs that the per-task overhead is
  at most `OVERHEAD_SHARE` of the chunk, from the mean run time measured so far) and
  returns their rows, one per run; a chunk lost with its worker is run again whole, so no
  row the client received is lost and none is stored twice;
- the workers this engine starts (a LocalCluster) run without the profiler and with slower
  event-loop health checks (`WORKER_CONFIG`); workers started by hand take the same
  settings from the environment (docs/benchmarks.md, Several machines);
- every worker readies the planner's kernels once when it joins (`WarmKernel`), not inside
  its first task;
- results are gathered by the client's event loop while the sweep stores the previous
  ones (`as_completed(with_results=True)`, taken in batches).
"""

from __future__ import annotations

import itertools
import logging
import math
import signal
import time
from collections.abc import Callable, Iterable, Iterator

import dask
from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from vosc_mission.sim.sweep_tasks import (
    LOST_RETRIES,
    Notify,
    SweepTask,
    lost_row,
    ready_kernels,
    run_task,
)

TASK_OVERHEAD_S = 0.007  # s of CPU per Dask task outside its runs (measured, module docstring)
OVERHEAD_SHARE = 0.01  # at most this share of a chunk's time goes to the task's overhead
MAX_CHUNK = 64  # runs per task at most (a lost chunk is run again whole)
CHUNKS_PER_THREAD = 4  # a sweep's runs in at least this many chunks per worker thread
THREADS_EVERY_S = 5.0  # s between counts of the cluster's worker threads
WORKER_CONFIG = {  # dask config of the workers this engine starts
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
}


def chunk_size(mean_run_s: float | None, runs_left: int, threads: int) -> int:
    """Runs per task: the fewest that keep TASK_OVERHEAD_S within OVERHEAD_SHARE of the
    chunk's time, at most MAX_CHUNK, and small enough that the runs left still make
    CHUNKS_PER_THREAD chunks per thread (the last ones balance the workers). 1 while no
    run time is known."""
    if not mean_run_s or mean_run_s <= 0 or runs_left <= 0:
        return 1
    # the rounding error of the division must not add a run (0.007 / (0.01 * 0.7) > 1.0)
    want = math.ceil(TASK_OVERHEAD_S / (OVERHEAD_SHARE * mean_run_s) * (1.0 - 1e-12))
    spread = runs_left // (CHUNKS_PER_THREAD * max(threads, 1))
    return max(1, min(want, MAX_CHUNK, spread))


def run_chunk(tasks: list[SweepTask], out_root: str) -> list[dict]:
    """Fly the runs of one chunk, in order; one row each."""
    return [run_task(t, out_root) for t in tasks]


class WarmKernel(WorkerPlugin):
    """Readies the planner's kernels on every worker once, when it joins."""

    name = "vosc-warm-kernel"

    def setup(self, worker) -> None:
        ready_kernels()


def register_warm_kernel(client: Client) -> None:
    """Install the kernel warm-up on the client's present and future workers."""
    client.register_plugin(WarmKernel())


class _Chunker:
    """Cuts the task stream into chunks sized from the run times seen so far."""

    def __init__(self, tasks: Iterable[SweepTask], total: int, threads: int) -> None:
        self.it, self.left, self.threads = iter(tasks), total, threads
        self.run_s = self.runs = 0.0

    def seen(self, rows: list[dict]) -> None:
        for r in rows:
            if r.get("task_s"):
                self.run_s += r["task_s"]
                self.runs += 1

    def next(self) -> list[SweepTask]:
        mean = self.run_s / self.runs if self.runs else None
        n = chunk_size(mean, self.left, self.threads)
        chunk = list(itertools.islice(self.it, n))
        self.left -= len(chunk)
        return chunk


def iter_dask(tasks: Iterable[SweepTask], total: int, out_root: str, client: Client,
              notify: Notify | None = None, on_chunk: Callable[[int], None] | None = None
              ) -> Iterator[dict]:
    """Rows as their chunks finish on a dask.distributed `client`.

    `total` is the number of tasks (chunk sizing); `on_chunk(n)` is told each chunk's size
    as it is submitted. At most two chunks per worker thread (counted every
    THREADS_EVERY_S) are in flight."""
    chunker = _Chunker(tasks, total, 1)
    seen = {"at": -math.inf}

    def window() -> int:  # 2 chunks per worker thread, recounted as workers join or leave
        if time.monotonic() - seen["at"] >= THREADS_EVERY_S:
            chunker.threads = sum(client.nthreads().values()) or 1
            seen["at"] = time.monotonic()
        return 2 * chunker.threads + 1
    ac = as_completed(with_results=True, raise_errors=False)
    inflight: dict = {}

    def submit(chunk: list[SweepTask], attempt: int) -> None:
        fut = client.submit(run_chunk, chunk, out_root, pure=False, retries=1)
        inflight[fut] = (chunk, attempt)
        ac.add(fut)
        if on_chunk:
            on_chunk(len(chunk))

    def refill() -> None:
        limit = window()
        while len(inflight) < limit and (chunk := chunker.next()):
            submit(chunk, 0)

    refill()
    try:
        for batch in ac.batches():
            for fut, result in batch:
                chunk, attempt = inflight.pop(fut)
                if fut.status == "finished":
                    rows = result
                else:
                    exc = result[1] if isinstance(result, tuple) and len(result) == 3 else None
                    reason = f"{type(exc).__name__}: {exc}" if exc else f"future {fut.status}"
                    if attempt < LOST_RETRIES:
                        if notify:
                            notify(f"{len(chunk)} runs from {chunk[0].key} lost ({reason}); "
                                   "resubmitted")
                        fut.release()
                        submit(chunk, attempt + 1)
                        continue
                    rows = [lost_row(t, reason) for t in chunk]
                fut.release()
                chunker.seen(rows)
                yield from rows
            refill()
    finally:  # stopped early: release what is still queued on the cluster
        if inflight:
            client.cancel(list(inflight))


def dask_client(scheduler: str | None, jobs: int):
    """(client, cluster or None): a Client on `scheduler`, or on a new LocalCluster of
    `jobs` single-threaded worker processes run with WORKER_CONFIG. Either way every
    worker readies the kernels when it joins."""
    if scheduler:
        client = Client(scheduler, timeout="20s")
        register_warm_kernel(client)
        return client, None
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the workers:
    try:  # Ctrl-C reaches only this process, which closes the cluster in order
        with dask.config.set(WORKER_CONFIG):  # handed to the worker processes by the nannies
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
    finally:
        signal.signal(signal.SIGINT, previous)
    client = Client(cluster)
    register_warm_kernel(client)
    return client, cluster
