"""`vosc bench sweep`: spec validation, local and Dask engines giving the same rows, resume,
Dask's chunk size, and a worker killed mid-sweep losing no finished row."""

from __future__ import annotations

import math
import os
import signal
import textwrap
from pathlib import Path

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from typer.testing import CliRunner

from vosc_mission.cli import app
from vosc_mission.mission import MissionError
from vosc_mission.sim.bench import RESULT_COLUMNS
from vosc_mission.sim.sweep import iter_tasks, run_sweep
from vosc_mission.sim.sweep_report import wilson
from vosc_mission.sim.sweep_spec import load_spec
from vosc_mission.sim.sweep_store import finished_keys, read_rows

TIMING = {"plan_ms_p50", "plan_ms_p99", "task_s"}  # wall clock: differs between runs
SMALL = """\
    planners: [vosc]
    families:
      - {family: exp3-random, counts: [2]}
    seeds: 2
    grid:
      risk: [0.05]
      margin: [0.0, 0.2]
"""


def write(tmp_path: Path, text: str, name: str = "spec.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def comparable(rows: list[dict]) -> list[dict]:
    return sorted(({k: x for k, x in r.items() if k not in TIMING} for r in rows),
                  key=lambda r: r["run_key"])


# ------------------------------------------------------------------ spec validation


def test_spec_counts_runs_and_points(tmp_path: Path):
    spec = load_spec(write(tmp_path, """\
        planners: [vosc, dwa]
        families:
          - {family: exp3-random, counts: [2, 4]}
          - {family: exp1-single-dynamic}
        seeds: {start: 10, count: 3}
        grid: {risk: [0.01, 0.1], margin: [0.0, 0.1, 0.2]}
    """))
    assert spec.params == ("risk", "margin") and len(spec.points) == 6
    assert spec.seeds == (10, 11, 12)
    # exp3 at 2 counts x 3 seeds, exp1 once (scripted), each x 2 planners x 6 points
    assert spec.total_runs == (2 * 3 + 1) * 2 * 6
    tasks = list(iter_tasks(spec))
    assert len(tasks) == spec.total_runs == len({t.key for t in tasks})
    t = next(t for t in tasks if t.experiment == "exp3-random" and t.point == (0.1, 0.2))
    assert t.mission.planner.risk == 0.1 and t.mission.planner.margin == 0.2
    assert t.mission.random_obstacles.seed == t.seed and t.run_dir == ""


def test_spec_random_sample_and_mission_file(tmp_path: Path):
    room = Path(__file__).resolve().parents[2] / "missions" / "paper_random_indoor.yaml"
    spec = load_spec(write(tmp_path, f"""\
        planners: [vosc]
        families:
          - {{mission: {room}, counts: [3], name: my-room}}
        seeds: [4, 7]
        random: {{samples: 5, seed: 1, margin: [0.0, 0.5], horizon: [2.0, 8.0]}}
    """))
    assert spec.mode == "random" and len(spec.points) == 5
    assert all(0.0 <= m <= 0.5 and 2.0 <= h <= 8.0 for m, h in spec.points)
    assert spec.scenarios[0].experiment == "my-room" and spec.scenarios[0].obstacles == 3
    assert spec.total_runs == 10


@pytest.mark.parametrize("body, field, words", [
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\ngrid: {risk: [0.05, 0.9]}",
     "grid.risk", "<= 0.5"),
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\ngrid: {riks: [0.1]}",
     "grid.riks", "did you mean 'risk'"),
    ("planners: [vosc, rrt]\nfamilies: [{family: exp3-random}]", "planners[1]", "'rrt'"),
    ("planners: [vosc]\nfamilies: [{family: exp4}]", "families[0].family", "'exp4'"),
    ("planners: [vosc]\nfamilies: [{family: exp1-single-dynamic, counts: [3]}]",
     "families[0].counts", "scripted"),
    ("planners: [vosc]\nfamilies: [{mission: nowhere.yaml}]", "families[0].mission",
     "no such file"),
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\nseeds: 0", "seeds", "[1, "),
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\ngrid: {margin: [0]}\n"
     "random: {samples: 2, margin: [0, 1]}", "random", "not both"),
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\nrandom: {samples: 2, margin: [1, 0]}",
     "random.margin", "low must be < high"),
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\n"
     "grid: {cruise_speed: [1.0, 50.0]}", "grid.cruise_speed", "vehicle.max_speed"),
    ("planners: [vosc]\nfamilies: [{family: exp3-random}]\nseed: 3", "seed", "did you mean"),
    ("planners: vosc\nfamilies: [{family: exp3-random}]", "planners", "must be a list"),
    ("planners: [vosc]\nfamilies: [{family: exp3-random, counts: [2, 4]},\n"
     "  {family: exp3-random, counts: [4]}]", "families", "exp3-random with 4 obstacles given twice"),
])
def test_spec_errors_name_file_field_value(tmp_path: Path, body: str, field: str, words: str):
    p = write(tmp_path, body)
    with pytest.raises(MissionError) as err:
        load_spec(p)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{p}: {field}: "), msg
    assert words in msg, msg


def test_cli_bad_spec_exits_2_with_one_line(tmp_path: Path):
    p = write(tmp_path, "planners: [vosc]\nfamilies: [{family: exp3-random}]\n"
                        "grid: {margin: [-1]}\n")
    res = CliRunner().invoke(app, ["bench", "sweep", str(p), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert f"{p}: grid.margin: must be >= 0 m" in res.output
    res = CliRunner().invoke(app, ["bench", "sweep", str(tmp_path / "none.yaml"),
                                   "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no such file" in res.output
    res = CliRunner().invoke(app, ["bench", "sweep", str(p), "--out", str(tmp_path / "o"),
                                   "--scheduler", "tcp://127.0.0.1:1"])
    assert res.exit_code == 2 and "--scheduler: only with --engine dask" in res.output


def test_wilson_interval():
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and 0.27 < hi < 0.28  # 0.2775 (textbook value)
    lo, hi = wilson(50, 100)
    assert abs(lo - 0.4038) < 1e-3 and abs(hi - 0.5962) < 1e-3


# ------------------------------------------------------------------ engines


@pytest.mark.bench
def test_local_sweep_writes_parquet_summary_and_plots(tmp_path: Path):
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["bench", "sweep", str(write(tmp_path, SMALL)), "--out",
                                   str(out), "--jobs", "1", "--keep-runs"])
    assert res.exit_code == 0, res.output
    assert "runs/s" in res.output and "4/4" in res.output
    rows = read_rows(out)
    assert len(rows) == 4 and {r["margin"] for r in rows} == {0.0, 0.2}
    assert list(rows[0])[: len(RESULT_COLUMNS)] == list(RESULT_COLUMNS)
    assert all(r["end_reason"] != "error" and isinstance(r["success"], int) for r in rows)
    for r in rows:
        assert (out / r["run_dir"] / "trajectory.csv").is_file()
    assert "| exp3-random | vosc | 0.05 | 0.2 | 2 |" in (out / "summary.md").read_text()
    assert (out / "sweep_risk.png").stat().st_size > 0
    assert (out / "sweep_margin.png").stat().st_size > 0
    # a second sweep into the same directory needs --resume
    res = CliRunner().invoke(app, ["bench", "sweep", str(tmp_path / "spec.yaml"), "--out",
                                   str(out)])
    assert res.exit_code == 2 and "--resume" in res.output


@pytest.mark.bench
def test_dask_local_cluster_gives_the_rows_of_the_local_engine(tmp_path: Path):
    distributed = pytest.importorskip("distributed")
    spec = load_spec(write(tmp_path, SMALL))
    run_sweep(spec, tmp_path / "local", engine="local", jobs=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        res = run_sweep(spec, tmp_path / "dask", client=client)
    assert res.ran == 4 and res.errors == 0
    local, dask = read_rows(tmp_path / "local"), read_rows(tmp_path / "dask")
    assert len(local) == len(dask) == 4
    assert comparable(local) == comparable(dask)
    assert not (tmp_path / "dask" / "runs").exists()  # no run directories without --keep-runs


@pytest.mark.bench
def test_stopped_sweep_keeps_its_rows_and_resume_finishes_it(tmp_path: Path):
    spec = load_spec(write(tmp_path, SMALL.replace("seeds: 2", "seeds: 3")))
    out = tmp_path / "o"

    def stop_after_two(done: int, total: int, row: dict) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, jobs=1, progress=stop_after_two, batch_rows=1)
    kept = finished_keys(out)
    assert len(kept) == 2
    res = run_sweep(spec, out, jobs=1, resume=True)
    assert (res.total, res.skipped, res.ran) == (6, 2, 4)
    rows = read_rows(out)
    assert len(rows) == 6 == len({r["run_key"] for r in rows}) and kept <= finished_keys(out)
    assert run_sweep(spec, out, jobs=1, resume=True).ran == 0


def test_chunk_size_amortises_the_task_overhead():
    pytest.importorskip("distributed")
    from vosc_mission.sim import sweep_dask as sd

    assert sd.chunk_size(None, 10_000, 2) == 1  # no run time known yet
    # 90 ms runs: 7 ms / (1 % of 90 ms) = 7.8 -> 8 runs per task
    assert sd.chunk_size(0.09, 10_000, 2) == math.ceil(
        sd.TASK_OVERHEAD_S / (sd.OVERHEAD_SHARE * 0.09)) == 8
    assert sd.chunk_size(0.09, 40, 2) == 40 // (sd.CHUNKS_PER_THREAD * 2)  # the tail spreads
    assert sd.chunk_size(0.09, 3, 2) == 1
    assert sd.chunk_size(1e-5, 10**6, 2) == sd.MAX_CHUNK
    assert sd.chunk_size(5.0, 10**6, 2) == 1  # a long run is worth a task of its own


@example(run_s=0.7, left=8, threads=1)  # 0.007 / (0.01 * 0.7) rounds above 1.0
@given(run_s=st.floats(1e-4, 10.0), left=st.integers(1, 10**6), threads=st.integers(1, 64))
def test_chunk_size_bounds(run_s: float, left: int, threads: int):
    pytest.importorskip("distributed")
    from vosc_mission.sim import sweep_dask as sd

    n = sd.chunk_size(run_s, left, threads)
    assert 1 <= n <= sd.MAX_CHUNK
    if n > 1:  # a chunk is never bigger than needed, nor than the tail allows
        assert sd.TASK_OVERHEAD_S / ((n - 1) * run_s) > sd.OVERHEAD_SHARE
        assert n * sd.CHUNKS_PER_THREAD * threads <= left


@pytest.mark.slow
def test_worker_killed_mid_sweep_loses_no_finished_row(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch):
    distributed = pytest.importorskip("distributed")
    from vosc_mission.sim import sweep_dask

    monkeypatch.setattr(sweep_dask, "CHUNKS_PER_THREAD", 1)  # chunks of several runs
    spec = load_spec(write(tmp_path, SMALL.replace("seeds: 2", "seeds: 8")))  # 16 runs
    out = tmp_path / "o"
    seen: dict = {}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        client.wait_for_workers(2)
        victim = sorted(client.scheduler_info()["workers"])[0]
        pid = client.run(os.getpid, workers=[victim])[victim]

        def kill_after_four(done: int, total: int, row: dict) -> None:
            if done == 4:
                seen["before"] = finished_keys(out)  # rows stored at the kill (batch of 1)
                os.kill(pid, signal.SIGKILL)  # the nanny starts a fresh worker later

        res = run_sweep(spec, out, client=client, progress=kill_after_four, batch_rows=1,
                        notify=lambda msg: seen.setdefault("notes", []).append(msg))
    rows = read_rows(out)
    assert res.ran == 16 and res.errors == 0, seen.get("notes")
    assert res.tasks < res.ran  # some tasks flew several runs (a lost one ran again whole)
    assert len(rows) == 16 == len({r["run_key"] for r in rows})
    assert len(seen["before"]) == 4 and seen["before"] <= finished_keys(out)
    run_sweep(spec, tmp_path / "local", jobs=1)
    assert comparable(rows) == comparable(read_rows(tmp_path / "local"))


def test_progress_line_says_done_rate_eta_failures():
    from vosc_mission.commands.sweep import sweep_line

    row = {"run_key": "exp3-random|vosc|n2|s0|margin=0.1", "success": 0, "contact": 1,
           "end_reason": "goal"}
    line = sweep_line(50, 200, 10.0, 3, 1, row)
    assert line.startswith("[50/200  25 %   10.0 s,   5.0 runs/s, ~30 s left, 3 failed, "
                           "1 errors]"), line
    assert line.endswith("exp3-random|vosc|n2|s0|margin=0.1: CONTACT")


def test_store_appends_parts_atomically(tmp_path: Path):
    from vosc_mission.sim.sweep_store import ParquetStore

    store = ParquetStore(tmp_path, ("margin",), batch_rows=2, batch_s=1e9)
    for i in range(5):
        store.add({"experiment": "x", "planner": "vosc", "obstacles": 2, "seed": i,
                   "success": 1, "run_key": f"k{i}", "margin": 0.1, "min_clearance_m": None})
    assert len(list((tmp_path / "results").glob("part-*.parquet"))) == 2  # 4 rows saved
    store.flush()
    assert not list((tmp_path / "results").glob("*.tmp"))
    rows = read_rows(tmp_path)
    assert [r["seed"] for r in rows] == [0, 1, 2, 3, 4] and rows[0]["min_clearance_m"] is None
    assert ParquetStore(tmp_path, ("margin",)).next_part == 4  # a resumed store goes on
