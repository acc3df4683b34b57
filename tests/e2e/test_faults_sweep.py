"""The fault sweep (docs/robustness.md): faults the other e2e files do not inject, through the mock vehicle and
the real MAVSDK. Each test: the vehicle ends safe, the service says what happened (exit
code, stderr line, events.jsonl, summary.json) and every line of the flight log parses.

The planner overruns are injected by tests/e2e/slow_planner.py (the real planner, then a
sleep on the event loop, as a hung or slow planner would). Run:
    python -m pytest -m slow tests/e2e/test_faults_sweep.py
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.e2e.logcheck import assert_log_readable
from tests.e2e.mockjudge import MOCK_GOAL_SLACK
from tests.e2e.test_fly_mission import (
    MISSION,
    _wait_rows,
    fly_args,
    free_udp_port,
    mock_states,
    mock_vehicle,
    run,
)
from vosc_mission.mission import load_mission
from vosc_mission.service.runner import MAX_LATE_DECISIONS
from vosc_mission.sim.metrics import judge_run

pytestmark = [pytest.mark.e2e, pytest.mark.slow]  # 10-25 s of flight each


def _slow_planner_fly(tmp_path: Path, at: float, duration: float, sleep_s: float,
                      *extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp) as ready:
        args = fly_args(ready, tp, log, "--on-exit", "hold", *extra)
        assert args[:3] == [sys.executable, "-m", "vosc_mission.cli"]
        cmd = [sys.executable, "-m", "tests.e2e.slow_planner", str(at), str(duration), str(sleep_s), *args[3:]]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=150,
                              cwd=Path(__file__).resolve().parents[2])
        time.sleep(0.3)  # let the mock log the last state change
    return proc, log


def _names(events: list[dict]) -> list[str]:
    return [e["event"] for e in events]


def test_planner_hang_mid_avoidance_watchdog_brakes_then_holds(tmp_path: Path) -> None:
    """One plan() call at t = 2 s (the obstacle crosses at 3 s) blocks the loop 1.6 s."""
    proc, log = _slow_planner_fly(tmp_path, 2.0, 0.05, 1.6)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "stalled" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    got = assert_log_readable(log, summary=True)
    names = _names(got["events"])
    assert "watchdog_brake" in names and "watchdog_hold" in names, names
    assert names.index("watchdog_brake") < names.index("watchdog_hold")
    brake = next(e for e in got["events"] if e["event"] == "watchdog_brake")
    hold = next(e for e in got["events"] if e["event"] == "watchdog_hold")
    assert hold["unix"] - brake["unix"] == pytest.approx(0.9, abs=0.3)  # brake at 0.1 s, Hold at 1 s
    assert got["summary"]["exit_code"] == 3 and got["summary"]["outcome"] == "failed"
    states = mock_states(log / "vehicle")
    assert "mode=HOLD" in states[-1] and "landed=IN_AIR" in states[-1], states[-3:]
    verdict = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv",
                        load_mission(MISSION), goal_slack=MOCK_GOAL_SLACK)
    assert not verdict.contact, verdict


def test_planner_overrunning_its_period_flies_those_decisions_and_goes_on(tmp_path: Path) -> None:
    """Every decision from t = 2 s to 3 s takes 30 ms more (period 20 ms): late, but within
    the 0.1 s command latency the planner allows for, so each is flown, not braked."""
    proc, log = _slow_planner_fly(tmp_path, 2.0, 1.0, 0.03)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = assert_log_readable(log, summary=True)
    late = [e for e in got["events"] if e["event"] == "late_decision"]  # (rate-limited log)
    assert late and all(e["flown"] for e in late if 1.9 <= e["t"] <= 3.2), late
    injected = [r for r in got["trajectory"]
                if 1.9 <= float(r["t"]) <= 3.2 and float(r["plan_ms"]) > 20.0]
    assert len(injected) >= 10, len(injected)
    assert not any(r["mode"] == "brake_late" for r in injected)
    assert all(abs(float(r["cmd_vx"])) + abs(float(r["cmd_vy"])) > 0.0 for r in injected)
    s = got["summary"]
    assert s["exit_code"] == 0 and s["goal_reached"] is True
    assert "watchdog_hold" not in _names(got["events"])  # a setpoint every 30-50 ms: no stall
    verdict = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv",
                        load_mission(MISSION), goal_slack=MOCK_GOAL_SLACK)
    assert verdict.reached_goal and not verdict.contact, verdict


def test_planner_always_late_brakes_then_ends_the_mission_saying_so(tmp_path: Path) -> None:
    """A planner that never makes its period by more than the latency it allows for (from
    t = 1 s every decision 120 ms over): the vehicle stays braked, and after
    MAX_LATE_DECISIONS in a row the mission ends in Hold, exit 3, "planner too slow"
    (--timeout 30 s is only a backstop)."""
    proc, log = _slow_planner_fly(tmp_path, 1.0, 1e6, 0.12, "--timeout", "30")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "planner too slow" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    got = assert_log_readable(log, summary=True)
    after = [r for r in got["trajectory"] if float(r["t"]) > 1.1]
    assert after and all(r["mode"].startswith("brake") for r in after), {r["mode"] for r in after}
    assert float(got["trajectory"][-1]["t"]) < 1.0 + MAX_LATE_DECISIONS * 0.16 + 1.0
    assert "planner too slow" in got["summary"]["reason"]
    states = mock_states(log / "vehicle")
    assert "mode=HOLD" in states[-1] and "landed=IN_AIR" in states[-1], states[-3:]


def test_sigterm_with_on_exit_land_lands_disarms_and_keeps_the_log(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp) as ready:
        proc = subprocess.Popen(fly_args(ready, tp, log, "--on-exit", "land"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_rows(log / "trajectory.csv", 100, timeout=60)  # ~2 s into the mission
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=90)
        finally:
            if proc.poll() is None:
                proc.kill()
        time.sleep(0.3)
    assert proc.returncode == 10, out + err
    assert "SIGTERM" in err or "signal" in err.lower(), err
    states = mock_states(log / "vehicle")
    assert states[-1].startswith("armed=False") and "landed=ON_GROUND" in states[-1], states[-3:]
    got = assert_log_readable(log, summary=True)
    names = _names(got["events"])
    for name in ("signal", "offboard_stopped", "landing", "landed"):
        assert name in names, (name, names)
    assert names.index("signal") < names.index("offboard_stopped") < names.index("landed")
    assert got["summary"]["outcome"] == "interrupted" and got["summary"]["exit_code"] == 10


def test_sigkill_leaves_every_log_line_intact(tmp_path: Path) -> None:
    """SIGKILL at a random-ish moment mid-flight, three times: every line already in the log
    parses (no torn row), the mock falls back to Hold by itself (offboard loss)."""
    for k, rows in enumerate((40, 75, 120)):
        log = tmp_path / f"log{k}"
        tp = free_udp_port()
        with mock_vehicle(log / "vehicle", tp) as ready:
            proc = subprocess.Popen(fly_args(ready, tp, log, "--on-exit", "land"),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                _wait_rows(log / "trajectory.csv", rows, timeout=60)
                proc.send_signal(signal.SIGKILL)
                proc.wait(10)
                time.sleep(2.0)  # COM_OF_LOSS_T 1 s -> Hold
            finally:
                if proc.poll() is None:
                    proc.kill()
            states = mock_states(log / "vehicle")
        assert "mode=HOLD" in states[-1] and "landed=IN_AIR" in states[-1], states[-3:]
        got = assert_log_readable(log, summary=False, min_rows=rows)
        assert "offboard_started" in _names(got["events"])
        events = (log / "vehicle" / "events.csv").read_text()
        assert "offboard control lost" in events


def test_acks_delayed_log_is_readable_and_says_why(tmp_path: Path) -> None:
    """The existing slow test checks exit 6 and the disarm; here: the log says TIMEOUT."""
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, "--ack-delay", "2.5") as ready:
        proc = run(fly_args(ready, tp, log, "--on-exit", "hold"), timeout=90)
        time.sleep(0.3)
    assert proc.returncode == 6, proc.stdout + proc.stderr
    got = assert_log_readable(log, summary=True, min_rows=0)
    assert got["summary"]["exit_code"] == 6
    assert "TIMEOUT" in json.dumps(got["summary"]) + json.dumps(got["events"])
    assert mock_states(log / "vehicle")[-1].startswith("armed=False")


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def test_fly_mission_with_the_builtin_mock_listens_only_on_loopback(tmp_path: Path) -> None:
    """The README demo: every socket of the service (track listener, MAVSDK's) and of the
    mock it starts (MAVLink, control, track sender) is bound to 127.0.0.1 mid-flight."""
    from tests.unit.test_exposure import _is_loopback, _process_sockets

    log = tmp_path / "log"
    proc = subprocess.Popen([sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(MISSION),
                             "--log", str(log), "--on-exit", "hold"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_rows(log / "trajectory.csv", 50, timeout=60)
        mocks = _children(proc.pid)
        assert len(mocks) == 1, mocks
        service, mock = _process_sockets(proc.pid), _process_sockets(mocks[0])
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out + err
    assert len(service) >= 2 and len(mock) >= 3, (service, mock)
    exposed = [s for s in service + mock if not _is_loopback(s[1])]
    assert exposed == [], f"bound beyond loopback: {exposed} (service {service}, mock {mock})"
