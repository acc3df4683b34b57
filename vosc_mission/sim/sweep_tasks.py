"""The runs of a sweep: what a task is, how one is flown and keyed, the row of a lost
one, and the kernel readiness of a worker (shared by the local pool and Dask)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from vosc_mission.mission import Mission
from vosc_mission.sim.sweep_spec import SweepSpec, apply_point

LOST_RETRIES = 3  # resubmissions of a task whose worker died (KilledWorker, lost futures)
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


def ready_kernels() -> None:
    """Name the per-user kernel cache and load (or compile) the planner's kernels: once
    per worker process, before its first run."""
    from vosc_mission.core.vosc import warm_up
    from vosc_mission.kernel_cache import configure

    configure()
    warm_up()
