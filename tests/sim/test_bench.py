"""Smoke runs of `vosc bench paper --quick` and `vosc bench latency --json` (marker bench)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vosc_mission.cli import app
from vosc_mission.mission import load_mission
from vosc_mission.planners import is_available
from vosc_mission.sim.bench import (
    EXP1,
    EXP2,
    EXP3,
    FAMILIES,
    FAST,
    RESULT_COLUMNS,
    Plan,
)
from vosc_mission.sim.bench_latency import threatening_scene

pytestmark = pytest.mark.bench

AGREED = ("experiment,planner,obstacles,seed,success,contact,min_clearance_m,path_length_m,"
          "flight_time_s,jerk_rms,plan_ms_p50,plan_ms_p99,run_dir").split(",")


def test_bench_paper_quick(tmp_path: Path):
    planners = [p for p in ("vosc", "dwa", "orca") if is_available(p)]
    out = tmp_path / "bench"
    res = CliRunner().invoke(app, ["bench", "paper", "--out", str(out), "--quick", "--jobs", "2",
                                   "--planners", ",".join(planners)])
    assert res.exit_code == 0, res.output
    with (out / "results.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames
        rows = list(reader)
    assert header[: len(AGREED)] == AGREED
    assert tuple(header) == RESULT_COLUMNS
    q = Plan.quick(1)
    per_planner = 2 + len(q.exp3_counts) + len(q.dense_counts) + len(q.noisy_counts) + len(
        q.fast_counts)
    assert len(rows) == per_planner * len(planners)
    assert {r["planner"] for r in rows} == set(planners)
    assert {r["experiment"] for r in rows} >= {EXP1, EXP2, EXP3}
    assert any("random" in r["experiment"] for r in rows)
    for r in rows:
        assert r["end_reason"] != "error", r
        run = out / r["run_dir"]
        assert not Path(r["run_dir"]).is_absolute()
        for name in ("trajectory.csv", "obstacles.csv", "summary.json", "mission.yaml"):
            assert (run / name).is_file(), run / name
        summary = json.loads((run / "summary.json").read_text())
        assert bool(summary["success"]) == (r["success"] == "1")
        flown = load_mission(run / "mission.yaml")
        if r["experiment"] not in (EXP1, EXP2):
            assert flown.random_obstacles.seed == int(r["seed"])
            assert flown.random_obstacles.count == int(r["obstacles"])
        if r["experiment"] == "random-noisy":
            assert flown.perception.position_noise > 0
    # mission.yaml is the exact mission: flying it again gives the same run
    from vosc_mission.sim.simulator import run_simulation

    r = next(r for r in rows if r["experiment"] == "random-noisy")
    again = run_simulation(load_mission(out / r["run_dir"] / "mission.yaml"), r["planner"])
    assert f"{again.path_length_m:.4f}" == r["path_length_m"]
    table = (out / "table.md").read_text()
    for heading in ("Experiment 1", "Experiment 2", "Experiment 3", "success rate",
                    "decision time", "Failed runs"):
        assert heading in table
    for png in ("fig10_exp1_trajectories.png", "fig13_exp2_trajectories.png",
                "fig11_exp1_velocity.png", "table3_exp3_metrics.png"):
        assert (out / png).stat().st_size > 10_000, png


def test_bench_paper_bad_input(tmp_path: Path):
    res = CliRunner().invoke(app, ["bench", "paper", "--out", str(tmp_path), "--planners", "nope"])
    assert res.exit_code == 2
    res = CliRunner().invoke(app, ["bench", "paper", "--out", str(tmp_path), "--seeds", "0"])
    assert res.exit_code == 2
    res = CliRunner().invoke(app, ["bench", "paper", "--out", str(tmp_path), "--families",
                                   "exp3-random,nope"])
    assert res.exit_code == 2
    assert res.output.strip() == ("--families: unknown family 'nope'; choose from "
                                  + ", ".join(FAMILIES))


def test_bench_families_select_the_runs():
    from vosc_mission.sim.bench import MISSION_FILES, build_specs, default_missions_dir

    missions = {e: load_mission(default_missions_dir() / f) for e, f in MISSION_FILES.items()}
    plan = Plan(seeds=2, families=(EXP1, FAST))
    specs = build_specs(missions, ["vosc", "dwa"], plan)
    assert {s.experiment for s in specs} == {EXP1, FAST}
    assert len(specs) == 2 * (1 + 2 * len(plan.fast_counts))
    every = build_specs(missions, ["vosc"], Plan(seeds=2))
    assert {s.experiment for s in every} == set(FAMILIES)


def _row(exp: str, planner: str, seed: int, success: int, path: float, speed: str) -> dict:
    return {"experiment": exp, "planner": planner, "obstacles": 4, "seed": seed,
            "success": success, "path_length_m": path, "flight_time_s": path / 2,
            "jerk_rms": 1.0, "min_avoid_speed_mps": speed, "accel_energy": 10.0}


def test_side_by_side_pairs_the_scenarios_both_flew():
    from vosc_mission.sim.bench_report import _side_by_side

    rows = [_row(EXP3, "vosc", 0, 1, 12.0, "1.5"), _row(EXP3, "dwa", 0, 1, 10.0, "1.0"),
            _row(EXP3, "vosc", 1, 1, 20.0, "0.5"), _row(EXP3, "dwa", 1, 0, 99.0, ""),
            _row(EXP3, "vosc", 2, 0, 99.0, ""), _row(EXP3, "dwa", 2, 1, 30.0, "2.0"),
            _row(FAST, "vosc", 0, 1, 5.0, ""), _row(FAST, "dwa", 0, 0, 5.0, "")]
    text = "\n".join(_side_by_side(rows, ["vosc", "dwa"]))
    assert "| room families: path length m | 12.00 | 10.00 | 1.20 |" in text  # seed 0 only
    assert "| room families: min speed while avoiding m/s | 1.50 | 1.00 | 1.50 |" in text
    assert "| room families: success | 2/3 | 2/3 | |" in text
    assert "| obstacles faster than the vehicle: success | 1/1 | 0/1 | |" in text
    assert "experiment 1" not in text  # no such runs
    assert _side_by_side(rows, ["vosc", "orca"]) == []


@pytest.mark.parametrize("clock", ["wall", "cpu"])
def test_bench_latency_json_only_on_stdout(clock):
    proc = subprocess.run(
        [sys.executable, "-m", "vosc_mission.cli", "bench", "latency", "--json", "--reps", "5",
         "--clock", clock,
         "--counts", "1,8", "--planners", "dwa" + (",orca,orca-doStep" if is_available("orca")
                                                  else "")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert isinstance(data, list) and data
    for row in data:
        assert set(row) == {"planner", "obstacles", "p50_ms", "p99_ms", "n"}
        assert row["n"] == 5 and 0 <= row["p50_ms"] <= row["p99_ms"]
    assert {r["obstacles"] for r in data} == {1, 8}


def test_latency_geometry_is_threatening():
    """Most generated obstacles have the current relative velocity inside their cone."""
    import numpy as np

    from vosc_mission.sim.bench_latency import LIMITS, POSITION

    rng = np.random.default_rng(1)
    v, obs = threatening_scene(rng, 400)
    d = obs.position - POSITION
    dist = np.linalg.norm(d, axis=1)
    assert np.all(dist <= LIMITS.sensing_range)
    rel = v - obs.velocity
    expanded = obs.radius + LIMITS.body_radius + 0.1
    cosb = np.einsum("ij,ij->i", rel, d) / (np.linalg.norm(rel, axis=1) * dist)
    inside = np.arccos(np.clip(cosb, -1, 1)) < np.arcsin(np.clip(expanded / dist, 0, 1))
    assert 0.7 < inside.mean() < 0.95


def test_bench_latency_rotates_the_planner_order_and_flushes_before_each_timed_call(
        monkeypatch):
    """Every planner follows every other one equally often (a fixed order would hand the
    coldest caches, after dwa's big arrays, to the same planner every time), and
    flush_mb reads the junk before each timed region."""
    from vosc_mission.sim import bench_latency as bl

    seen: list[str] = []
    flushes: list[str] = []

    class Fake:
        def __init__(self, name):
            self.name = name

        def plan(self, t, p, v, obs):
            import numpy as np

            from vosc_mission.core.types import PlanDecision
            seen.append(self.name)
            return PlanDecision(np.zeros(3))

    monkeypatch.setattr(bl, "_make", lambda name, lim, prm: Fake(name))
    real_timed = bl._timed_call

    def timed(name, pl, t, v, obs, clock, before):
        def spy():
            flushes.append(name)
            return before()
        return real_timed(name, pl, t, v, obs, clock, spy)

    monkeypatch.setattr(bl, "_timed_call", timed)
    rows = bl.measure_latency(("a", "b", "c"), (1,), reps=6, warmup=0, flush_mb=0.01)
    assert [r.n for r in rows] == [6, 6, 6]
    assert seen[:9] == ["a", "b", "c", "b", "c", "a", "c", "a", "b"]
    assert flushes == seen


def test_bench_latency_bad_flush_size():
    res = CliRunner().invoke(app, ["bench", "latency", "--flush-mb", "-1"])
    assert res.exit_code == 2 and "--flush-mb" in res.output
