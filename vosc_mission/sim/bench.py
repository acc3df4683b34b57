"""`vosc bench paper`: the paper's experiments and harder families, every planner, in parallel.

Families (experiment column of results.csv):
- exp1-single-dynamic: missions/paper_single_dynamic.yaml (deterministic, one run each);
- exp2-multi-dynamic: missions/paper_multi_dynamic.yaml;
- exp3-random: missions/paper_random_indoor.yaml with 2..8 moving obstacles, seeds 0..N-1;
- random-dense: the same room with 16 and 32 obstacles;
- random-noisy: 4 and 8 obstacles, tracks with 0.1 m position noise per axis and the
  matching covariance (exercises VOSC's risk inflation; the baselines ignore covariance);
- random-fast: 2 and 4 obstacles moving at 1.2-1.5 x the vehicle's max speed.

Each run directory holds trajectory.csv, obstacles.csv, summary.json (run_simulation) and
mission.yaml (mission.dump_mission of the exact mission flown, seed included).
"""

from __future__ import annotations

import csv
import math
import os
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from vosc_mission.mission import Mission

RESULT_COLUMNS: tuple[str, ...] = (
    "experiment", "planner", "obstacles", "seed", "success", "contact", "min_clearance_m",
    "path_length_m", "flight_time_s", "jerk_rms", "plan_ms_p50", "plan_ms_p99", "run_dir",
    # extras after the agreed columns
    "reached_goal", "end_reason", "contact_t_s", "final_distance_m", "replans",
    "geofence_violation_m", "error", "min_avoid_speed_mps", "accel_energy",
)
GEOFENCE_TOLERANCE_M = 0.1  # m outside the mission geofence that counts as leaving it
PAPER_PLANNERS: tuple[str, ...] = ("vosc", "bspline", "dwa", "orca")
EXP1, EXP2, EXP3 = "exp1-single-dynamic", "exp2-multi-dynamic", "exp3-random"
DENSE, NOISY, FAST = "random-dense", "random-noisy", "random-fast"
EXP3_COUNTS = (2, 3, 4, 5, 6, 7, 8)
NOISE_M = 0.1  # m, per-axis position noise of the noisy family
FAST_FACTOR = (1.2, 1.5)  # obstacle speed range / vehicle max speed in the fast family

FAMILIES: tuple[str, ...] = (EXP1, EXP2, EXP3, DENSE, NOISY, FAST)

MISSION_FILES = {
    EXP1: "paper_single_dynamic.yaml",
    EXP2: "paper_multi_dynamic.yaml",
    EXP3: "paper_random_indoor.yaml",
}


def default_missions_dir() -> Path:
    """missions/ of the source checkout (the package sits next to it)."""
    return Path(__file__).resolve().parents[2] / "missions"


@dataclass(frozen=True)
class RunSpec:
    experiment: str
    planner: str
    obstacles: int
    seed: int
    mission: Mission
    run_dir: str  # relative to the output directory; "" = write no directory


@dataclass(frozen=True)
class Plan:
    """Which families and counts to run."""

    seeds: int = 10
    exp3_counts: tuple[int, ...] = EXP3_COUNTS
    dense_counts: tuple[int, ...] = (16, 32)
    noisy_counts: tuple[int, ...] = (4, 8)
    fast_counts: tuple[int, ...] = (2, 4)
    scripted: bool = True  # experiments 1 and 2
    families: tuple[str, ...] = ()  # only these families (FAMILIES); () = every one

    @staticmethod
    def quick(seeds: int = 1) -> Plan:
        return Plan(seeds=seeds, exp3_counts=(2, 8), dense_counts=(16,), noisy_counts=(4,),
                    fast_counts=(2,))


def _random_variant(base: Mission, count: int, seed: int, *, noise: float | None = None,
                    speed: tuple[float, float] | None = None, tag: str) -> Mission:
    ro = base.random_obstacles
    if ro is None:
        raise ValueError(f"{base.source}: random_obstacles: needed for the random families")
    ro = replace(ro, count=count, seed=seed)
    if speed is not None:
        ro = replace(ro, speed_min=speed[0], speed_max=speed[1])
    m = replace(base, random_obstacles=ro, name=f"{base.name}-{tag}-n{count}-s{seed}")
    if noise is not None:
        m = replace(m, perception=replace(m.perception, position_noise=noise))
    return m


def build_specs(
    missions: dict[str, Mission], planners: Sequence[str], plan: Plan
) -> list[RunSpec]:
    """Every run of the benchmark, in a stable order."""
    specs: list[RunSpec] = []

    def add(exp: str, mission: Mission, count: int, seed: int) -> None:
        if plan.families and exp not in plan.families:
            return
        for p in planners:
            specs.append(RunSpec(exp, p, count, seed, mission, f"{exp}/{p}-n{count}-s{seed}"))

    if plan.scripted:
        for exp in (EXP1, EXP2):
            m = missions[exp]
            add(exp, m, len(m.world(0)), 0)
    base = missions[EXP3]
    vmax = base.vehicle.max_speed
    seeds = range(plan.seeds)
    for n in plan.exp3_counts:
        for s in seeds:
            add(EXP3, _random_variant(base, n, s, tag="exp3"), n, s)
    for n in plan.dense_counts:
        for s in seeds:
            add(DENSE, _random_variant(base, n, s, tag="dense"), n, s)
    for n in plan.noisy_counts:
        for s in seeds:
            add(NOISY, _random_variant(base, n, s, noise=NOISE_M, tag="noisy"), n, s)
    fast = (FAST_FACTOR[0] * vmax, FAST_FACTOR[1] * vmax)
    for n in plan.fast_counts:
        for s in seeds:
            add(FAST, _random_variant(base, n, s, speed=fast, tag="fast"), n, s)
    return specs


def run_one(spec: RunSpec, out_root: str) -> dict:
    """Fly one spec; write its directory (none when spec.run_dir is ""); return its
    results.csv row (never raises)."""
    from vosc_mission.mission import dump_mission
    from vosc_mission.sim.simulator import run_simulation

    run_dir = Path(out_root) / spec.run_dir if spec.run_dir else None
    row: dict = {c: "" for c in RESULT_COLUMNS}
    row.update(experiment=spec.experiment, planner=spec.planner, obstacles=spec.obstacles,
               seed=spec.seed, run_dir=spec.run_dir)
    try:
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "mission.yaml").write_text(dump_mission(spec.mission))
        s = run_simulation(spec.mission, spec.planner, out_dir=run_dir, seed=spec.seed,
                           mcap=False)  # ~0.15 s a run: +50 % on the dense rooms
    except Exception as exc:  # a crashed run is a failed run, reported with its reason
        row.update(success=0, contact=0, reached_goal=0, end_reason="error",
                   error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300])
        if run_dir is not None:
            (run_dir / "error.txt").write_text(traceback.format_exc())
        return row
    row.update(
        success=int(s.success), contact=int(s.contact),
        min_clearance_m=_num(s.min_clearance_m), path_length_m=_num(s.path_length_m),
        flight_time_s=_num(s.flight_time_s), jerk_rms=_num(s.jerk_rms),
        plan_ms_p50=_num(s.plan_ms_p50, 4), plan_ms_p99=_num(s.plan_ms_p99, 4),
        reached_goal=int(s.reached_goal), end_reason=s.end_reason,
        contact_t_s=_num(s.contact_t_s), final_distance_m=_num(s.final_distance_m),
        replans=s.replans,
        geofence_violation_m=_num(getattr(s, "geofence_violation_m", None)),
        min_avoid_speed_mps=_num(s.min_avoid_speed_mps), accel_energy=_num(s.accel_energy),
    )
    return row


def _num(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(float(x)):
        return ""
    return f"{float(x):.{digits}f}"


def run_specs(
    specs: Sequence[RunSpec], out_dir: Path, jobs: int,
    progress: Callable[[int, int, dict], None] | None = None,
) -> list[dict]:
    """Run every spec (in `jobs` processes when jobs > 1); rows in the order of specs."""
    rows: list[dict | None] = [None] * len(specs)
    done = 0
    if jobs <= 1:
        for i, spec in enumerate(specs):
            rows[i] = run_one(spec, str(out_dir))
            done += 1
            if progress:
                progress(done, len(specs), rows[i])
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_one, spec, str(out_dir)): i for i, spec in enumerate(specs)}
            for fut in as_completed(futures):
                i = futures[fut]
                rows[i] = fut.result()
                done += 1
                if progress:
                    progress(done, len(specs), rows[i])
    return [r for r in rows if r is not None]


def write_results(rows: Iterable[dict], path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(RESULT_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow(r)


def run_paper(
    out_dir: Path,
    missions_dir: Path,
    planners: Sequence[str] = PAPER_PLANNERS,
    plan: Plan | None = None,
    jobs: int | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
) -> tuple[list[dict], dict[str, Mission]]:
    """The benchmark's runs and results.csv in out_dir; `sim.bench_report.write_report`
    adds table.md and the PNG plots. Returns (rows, the missions by experiment)."""
    from vosc_mission.mission import load_mission

    plan = plan or Plan()
    missions = {exp: load_mission(missions_dir / f) for exp, f in MISSION_FILES.items()}
    specs = build_specs(missions, planners, plan)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = run_specs(specs, out_dir, jobs or os.cpu_count() or 1, progress)
    write_results(rows, out_dir / "results.csv")
    return rows, missions


def summarize_groups(rows: Sequence[dict]) -> dict[tuple[str, str, int], dict]:
    """Aggregates per (experiment, planner, obstacles): n, success rate, means over successful
    runs (path, time, jerk, energy proxy), the slowest speed while avoiding over successful
    runs, worst and mean min clearance, median of the per-run p50 and median of the per-run
    p99 decision times."""
    groups: dict[tuple[str, str, int], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["experiment"], r["planner"], int(r["obstacles"])), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if str(r["success"]) == "1"]
        out[key] = {
            "n": len(rs),
            "success": len(ok),
            "contact": sum(str(r["contact"]) == "1" for r in rs),
            "timeout": sum(r.get("end_reason") in ("timeout", "planner_done") and
                           str(r["contact"]) != "1" for r in rs),
            "error": sum(r.get("end_reason") == "error" for r in rs),
            "geofence_out": sum(float(r.get("geofence_violation_m") or 0.0)
                                > GEOFENCE_TOLERANCE_M for r in rs),
            "path_length_m": _mean(ok, "path_length_m"),
            "flight_time_s": _mean(ok, "flight_time_s"),
            "jerk_rms": _mean(ok, "jerk_rms"),
            "min_avoid_speed": _agg(ok, "min_avoid_speed_mps", np.min),
            "accel_energy": _mean(ok, "accel_energy"),
            "min_clearance_worst": _agg(rs, "min_clearance_m", np.min),
            "min_clearance_mean": _agg(rs, "min_clearance_m", np.mean),
            "plan_ms_p50": _agg(rs, "plan_ms_p50", np.median),
            "plan_ms_p99": _agg(rs, "plan_ms_p99", np.median),
        }
    return out


def _values(rs: Sequence[dict], key: str) -> list[float]:
    return [float(r[key]) for r in rs if str(r.get(key, "")) != ""]


def _mean(rs: Sequence[dict], key: str) -> float:
    vals = _values(rs, key)
    return float(np.mean(vals)) if vals else math.nan


def _agg(rs: Sequence[dict], key: str, fn) -> float:
    vals = _values(rs, key)
    return float(fn(vals)) if vals else math.nan
