"""flight.mcap: written by the simulator and the flight log, read back with the `mcap`
reader and checked against the CSVs; a failing MCAP copy never stops the CSV log."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tests.mcapcheck import check_run, read_mcap
from vosc_mission import mcaplog
from vosc_mission.mission import load_mission
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.sim.simulator import run_simulation

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["crossing.yaml", "static_cluster.yaml"])
def test_simulation_writes_the_same_run_as_mcap(tmp_path: Path, name: str) -> None:
    summary = run_simulation(load_mission(ROOT / "missions" / "cases" / name), "vosc",
                             out_dir=tmp_path)
    m = check_run(tmp_path, service=False)
    assert len(m["messages"]["/vehicle/state"]) == summary.steps
    assert m["messages"]["/tracks"] == []  # the simulator has no track feed
    ends = m["messages"]["/events"][-1]
    assert ends["fields"]["reason"] == summary.end_reason
    first = m["messages"]["/obstacles"][0]["obstacles"][0]
    assert len(first["velocity"]) == 3  # the true velocity, which obstacles.csv lacks


def test_simulation_without_mcap_writes_none(tmp_path: Path) -> None:
    run_simulation(load_mission(ROOT / "missions" / "cases" / "crossing.yaml"), "vosc",
                   out_dir=tmp_path, mcap=False)
    assert not (tmp_path / "flight.mcap").exists() and (tmp_path / "trajectory.csv").exists()


def _track(i: int, cov: bool) -> SimpleNamespace:
    return SimpleNamespace(id=f"trk-{i}", stamp=100.0 + i, position=np.array([i, 2.0, 3.0]),
                           velocity=None if i % 2 else np.array([0.5, 0.0, 0.0]), radius=0.5,
                           covariance=np.eye(3) * 0.01 if cov else None)


def _fly_synthetic(log: FlightLog, cycles: int) -> None:
    log.event("start", None, mission="synthetic")
    for k in range(cycles):
        t = 0.02 * k
        unix = 1_765_530_000.0 + t
        for j in range(2):
            log.track(t, unix - 0.005, _track(k * 2 + j, cov=bool(j)))
        n = k % 3  # 0, 1 or 2 obstacles this cycle
        ids = [f"trk-{j}" for j in range(n)]
        pos = np.arange(3 * n, dtype=float).reshape(n, 3)
        log.cycle(t, np.array([t, 0, 2.5]), np.array([1.0, 0, 0]), np.array([1.0, 0.1, 0]),
                  "avoid" if n else "track", n, k % 10 == 0, n, 0.2, 90.0, np.array([1.0, 0, 0]),
                  n, 3.0, 0.1, math.nan if k == 0 else 8.0, unix, "OFFBOARD")
        log.obstacles(t, ids, pos, np.full(n, 0.5), np.ones((n, 3)), None)
        if k == cycles // 2:
            log.event("mode", t, mode="avoid", nearest=float("nan"))
    log.summary({"setpoints": cycles, "exit_code": 0, "bad": float("inf")})
    log.close()


def test_flight_log_writes_the_same_log_as_mcap(tmp_path: Path) -> None:
    log = FlightLog(tmp_path)
    _fly_synthetic(log, 120)
    m = check_run(tmp_path, service=True, scene=False)  # FlightLog alone: no loop, no scene
    assert len(m["messages"]["/tracks"]) == 240
    cov = [tr["covariance"] for tr in m["messages"]["/tracks"]]
    assert cov[0] is None and cov[1] == [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]
    assert m["messages"]["/command"][0]["track_latency_ms"] is None  # NaN -> null
    assert m["messages"]["/events"][1]["fields"]["nearest"] is None
    assert m["log_times"]["/vehicle/state"][0] == 1_765_530_000 * 10**9  # UNIX clock
    assert json.loads(m["metadata"]["summary"]["json"])["bad"] is None


def test_a_failing_mcap_copy_never_stops_the_csv_log(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    log = FlightLog(tmp_path)
    calls = {"n": 0}

    def broken(*args, **kwargs) -> None:
        calls["n"] += 1
        if calls["n"] > 5:
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(mcaplog.McapLog, "cycle", broken)
    _fly_synthetic(log, 20)
    assert log.mcap_error is not None and "No space left" in log.mcap_error
    assert len((tmp_path / "trajectory.csv").read_text().splitlines()) == 21
    events = [json.loads(line)["event"] for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events.count("mcap_failed") == 1
    m = read_mcap(tmp_path / "flight.mcap")  # closed cleanly at the failure, still readable
    assert len(m["messages"]["/obstacles"]) > 0


def test_mcap_write_cost_per_cycle_is_bounded(tmp_path: Path) -> None:
    """One service cycle (3 messages + 8 obstacles): median well under 1 % of a 20 ms period
    (measured, printed; the bound is loose because the machine is shared)."""
    import time

    log = mcaplog.McapLog(tmp_path / "x.mcap")
    ids = [f"o{i}" for i in range(8)]
    pos, vel, rad, sig = np.ones((8, 3)), np.ones((8, 3)), np.full(8, 0.4), np.zeros(8)
    v = np.array([1.0, 2.0, 3.0])
    cost = []
    for k in range(3000):
        t0 = time.perf_counter()
        log.cycle(1e9 + 0.02 * k, 0.02 * k, v, v, v, "track", 1, False, 8, 0.2, 0.0, v, 8, 3.0,
                  0.1, 8.0, "OFFBOARD")
        log.obstacles(1e9 + 0.02 * k, 0.02 * k, ids, pos, rad, vel, sig)
        cost.append(time.perf_counter() - t0)
    log.close()
    p50, p99 = np.percentile(np.array(cost) * 1e3, [50, 99])
    print(f"\nmcap cost per cycle: p50 {p50:.3f} ms, p99 {p99:.3f} ms")
    assert p50 < 0.5


def test_plot_scene_from_flight_mcap_also_after_a_crash(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from vosc_mission.cli import app
    from vosc_mission.scene import closest_approach, read_scene

    mission = ROOT / "missions" / "cases" / "crossing.yaml"
    summary = run_simulation(load_mission(mission), "vosc", out_dir=tmp_path)
    log = read_scene(tmp_path / "flight.mcap")
    assert abs(closest_approach(log) - summary.min_clearance_t_s) <= 0.021  # one step
    r = CliRunner().invoke(app, ["plot", str(tmp_path), "--scene", "--mission", str(mission)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "scene_3d.png").stat().st_size > 10_000
    whole = (tmp_path / "flight.mcap").read_bytes()
    (tmp_path / "flight.mcap").write_bytes(whole[: len(whole) // 2])  # no summary, torn chunk
    assert 0 < len(read_scene(tmp_path / "flight.mcap").t) < len(log.t)
    (tmp_path / "flight.mcap").write_bytes(b"junk")
    r = CliRunner().invoke(app, ["plot", str(tmp_path), "--scene"])
    assert r.exit_code == 2 and "cannot read the MCAP log" in r.output
