"""Decision time of one plan() step against M obstacles in range, planners side by side.

Geometry (seeded, ENU): the vehicle flies along +x at 80 % of max speed (experiment-1
limits: 5 m/s, 5 m/s^2, sensing 15 m). Obstacles of radius 0.3-1.0 m are placed inside the
sensing range, between max(3 m, 3 expanded radii) and 95 % of the range; THREAT_SHARE of them so that their relative collision cone (expanded radius
= obstacle + body radius + margin) contains the current relative velocity (angle to the cone
axis below 60 % of the half-angle), the rest anywhere in range. Every obstacle moves at up
to 60 % of the vehicle's max speed and carries a 5 cm position covariance.

For each M, one planner instance per name is fed the same fresh geometry every repetition
(mission time advancing by 20 ms), planners interleaved, so every planner sees the same
inputs under the same machine load. The order rotates by one planner per repetition:
each call finds the caches as the previous planner left them (DWA's large arrays evict
them), and a fixed order would give one planner the coldest caches every time. Only the
plan() call is timed (perf_counter_ns). With flush_mb > 0 the caches are made cold on
purpose before every timed region (a pass over that many MB; for orca-doStep after its
untimed loading of the agents, right before doStep), as between two steps in flight.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vosc_mission.core.types import Obstacles, PlannerParams, VehicleLimits

OBSTACLE_COUNTS: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 64, 128, 256)
LATENCY_PLANNERS: tuple[str, ...] = ("vosc", "orca", "orca-doStep", "dwa")
THREAT_SHARE = 0.8
LIMITS = VehicleLimits(max_speed=5.0, max_accel=5.0, body_radius=0.2, sensing_range=15.0)
ROUTE = np.array([[0.0, 0.0, 10.0], [300.0, 0.0, 10.0]])
POSITION = np.array([10.0, 0.0, 10.0])
STEP_S = 0.02
MIN_DISTANCE = 3.0  # m, nearest obstacle centre


@dataclass(frozen=True)
class LatencyRow:
    planner: str
    obstacles: int
    p50_ms: float
    p99_ms: float
    n: int

    def to_dict(self) -> dict:
        return {"planner": self.planner, "obstacles": self.obstacles,
                "p50_ms": self.p50_ms, "p99_ms": self.p99_ms, "n": self.n}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def threatening_scene(
    rng: np.random.Generator, m: int, limits: VehicleLimits = LIMITS,
    params: PlannerParams | None = None,
) -> tuple[np.ndarray, Obstacles]:
    """(vehicle velocity (3,), M obstacles) around POSITION; see the module docstring."""
    params = params or PlannerParams()
    heading = _unit(np.array([1.0, 0.0, 0.0]) + rng.normal(0.0, 0.05, 3))
    v = heading * 0.8 * limits.max_speed
    radius = rng.uniform(0.3, 1.0, m)
    expanded = radius + limits.body_radius + params.margin
    speed_o = rng.uniform(0.0, 0.6 * limits.max_speed, m)
    vel_o = _unit(rng.normal(size=(m, 3))) * speed_o[:, None]
    rel = v[None, :] - vel_o  # (m, 3) relative velocity
    axis_rel = _unit(rel)
    # not closer than MIN_DISTANCE (or 3 expanded radii): threatening, not already inside
    # a radius grown by the planner's own inflation (covariance, speed)
    near = np.maximum(3.0 * expanded, MIN_DISTANCE)
    d = rng.uniform(near, 0.95 * limits.sensing_range)
    # direction from the vehicle to the obstacle: within 60 % of the cone half-angle of v_r
    half = np.arcsin(np.clip(expanded / d, 0.0, 1.0))
    tilt = rng.uniform(0.0, 0.6, m) * half
    perp = _unit(np.cross(axis_rel, rng.normal(size=(m, 3))))
    direction = axis_rel * np.cos(tilt)[:, None] + perp * np.sin(tilt)[:, None]
    random_dir = _unit(rng.normal(size=(m, 3)))
    threat = rng.random(m) < THREAT_SHARE
    direction = np.where(threat[:, None], direction, random_dir)
    pos = POSITION + direction * d[:, None]
    cov = np.broadcast_to(np.eye(3) * 0.05**2, (m, 3, 3)).copy()
    ids = tuple(f"o{i}" for i in range(m))
    return v, Obstacles(ids, pos, vel_o, radius, cov)


ORCA_STEP = "orca-doStep"  # the RVO2 C++ doStep alone, without the Python binding calls


def _make(name: str, limits: VehicleLimits, params: PlannerParams):
    from vosc_mission.planners import planner_class

    return planner_class("orca" if name == ORCA_STEP else name)(ROUTE, limits, params)


CLOCKS: dict[str, Callable[[], int]] = {
    "wall": time.perf_counter_ns,  # elapsed time, includes preemption by other processes
    "cpu": time.thread_time_ns,  # CPU time of this thread: robust on a loaded machine
}


def _no_flush() -> None:
    return None


def _timed_call(name: str, pl, t: float, v: np.ndarray, obs: Obstacles,
                clock: Callable[[], int] = time.perf_counter_ns,
                before: Callable[[], object] = _no_flush):
    """(decision, ns): the whole plan() call, or only doStep for ORCA_STEP; `before` runs
    right before the timed region."""
    if name != ORCA_STEP:
        before()
        t0 = clock()
        dec = pl.plan(t, POSITION, v, obs)
        return dec, clock() - t0
    early, ctx = pl.load(t, POSITION, v, obs)
    if early is not None:
        return early, 0
    before()
    t0 = clock()
    pl._sim.doStep()
    ns = clock() - t0
    return pl.finish(ctx), ns


def measure_latency(
    planners: Sequence[str] = LATENCY_PLANNERS,
    counts: Sequence[int] = OBSTACLE_COUNTS,
    reps: int = 1000,
    seed: int = 0,
    budget_s: float = 4.0,
    warmup: int = 20,
    progress: Callable[[str], None] | None = None,
    clock: str = "wall",
    flush_mb: float = 0.0,
) -> list[LatencyRow]:
    """p50/p99 decision time (ms) per planner and obstacle count.

    A planner stops early at one count once its timed calls exceed `budget_s` seconds
    (n then says how many calls were timed). Planners whose module cannot be loaded
    raise (the caller filters unavailable ones first). clock: "wall" (perf_counter) or
    "cpu" (this thread's CPU time, which excludes time the OS gave to other processes).
    flush_mb > 0: read that many MB before every timed region (cold caches).
    """
    tick = CLOCKS[clock]
    before = _no_flush
    if flush_mb > 0.0:
        junk = np.ones(max(1, int(flush_mb * 1e6 / 8)))
        before = junk.sum
    params = PlannerParams()
    rows: list[LatencyRow] = []
    for m in counts:
        rng = np.random.default_rng([seed, m])
        scenes = [threatening_scene(rng, m, LIMITS, params) for _ in range(reps + warmup)]
        inst = {name: _make(name, LIMITS, params) for name in planners}
        samples: dict[str, list[int]] = {name: [] for name in planners}
        spent = dict.fromkeys(planners, 0)
        gc.collect()
        budget_ns = int(budget_s * 1e9)
        for k, (v, obs) in enumerate(scenes):
            t = (k + 1) * STEP_S
            r = k % len(planners)
            for name in tuple(planners[r:]) + tuple(planners[:r]):
                if spent[name] > budget_ns:
                    continue
                dec, dt_ns = _timed_call(name, inst[name], t, v, obs, tick, before)
                if not np.all(np.isfinite(dec.velocity)):
                    raise RuntimeError(f"{name}: non-finite command at M={m}")
                if k >= warmup:
                    samples[name].append(dt_ns)
                    spent[name] += dt_ns
        for name in planners:
            arr = np.asarray(samples[name], float) / 1e6
            rows.append(LatencyRow(
                name, m, float(np.percentile(arr, 50)), float(np.percentile(arr, 99)),
                int(arr.size),
            ))
            if progress is not None:
                progress(f"latency {name:>6} M={m:<4} p50 {rows[-1].p50_ms:8.3f} ms  "
                         f"p99 {rows[-1].p99_ms:8.3f} ms  n={arr.size}")
    return rows


def latency_table(rows: Sequence[LatencyRow]) -> str:
    """Markdown table: one line per obstacle count, p50 / p99 ms per planner."""
    names = list(dict.fromkeys(r.planner for r in rows))
    counts = list(dict.fromkeys(r.obstacles for r in rows))
    by = {(r.planner, r.obstacles): r for r in rows}
    head = "| M | " + " | ".join(f"{n} p50 ms | {n} p99 ms" for n in names) + " |"
    sep = "|---:|" + "---:|---:|" * len(names)
    lines = [head, sep]
    for m in counts:
        cells = []
        for n in names:
            r = by.get((n, m))
            cells += [_fmt(r.p50_ms) if r else "-", _fmt(r.p99_ms) if r else "-"]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3f}" if x < 10 else f"{x:.1f}"


def profile_planner(name: str, m: int, reps: int = 300, seed: int = 0, top: int = 15
                    ) -> tuple[float, list[tuple[str, int, float, float]]]:
    """cProfile of `reps` plan() calls of planner `name` against m threatening obstacles.

    Returns (mean ms per call under the profiler, rows of (function, calls, own-time share,
    cumulative share)), shares of the total profiled time, sorted by cumulative share.
    """
    import cProfile
    import pstats

    params = PlannerParams()
    rng = np.random.default_rng([seed, m])
    scenes = [threatening_scene(rng, m, LIMITS, params) for _ in range(reps + 20)]
    pl = _make(name, LIMITS, params)
    for k in range(20):
        pl.plan((k + 1) * STEP_S, POSITION, *scenes[k])
    prof = cProfile.Profile()
    prof.enable()
    for k in range(20, reps + 20):
        pl.plan((k + 1) * STEP_S, POSITION, *scenes[k])
    prof.disable()
    stats = pstats.Stats(prof)
    total = max(stats.total_tt, 1e-12)
    rows = []
    for (file, line, func), (_cc, nc, tt, ct, _callers) in stats.stats.items():
        short = file.split("site-packages/")[-1].split("vosc_mission/")[-1]
        rows.append((f"{short}:{line}({func})", int(nc), tt / total, ct / total))
    rows.sort(key=lambda r: r[3], reverse=True)
    return total / reps * 1e3, rows[:top]
