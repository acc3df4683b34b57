"""Faults injected through the mock vehicle during `vosc fly-mission` (the fault sweep of docs/robustness.md).

Each test: the vehicle ends safe (Hold, or disarmed on the ground), the service says what
happened (exit code, events.jsonl) and the flight log up to the fault is readable.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.logcheck import assert_log_readable
from tests.e2e.test_fly_mission import (
    _wait_rows,
    fly_args,
    free_udp_port,
    mock_states,
    mock_vehicle,
    run,
)
from vosc_mission.sim.metrics import read_trajectory

# Each flight takes 8-20 s: behind the slow marker (run: python -m pytest -m slow tests/e2e).
pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _events(log: Path) -> list[dict]:
    return [json.loads(line) for line in (log / "events.jsonl").read_text().splitlines()]


def _fly_with(tmp_path: Path, *mock_args: str, fly_extra: tuple[str, ...] = ("--on-exit", "hold"),
              timeout: float = 120) -> tuple[subprocess.CompletedProcess, Path]:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, *mock_args) as ready:
        proc = run(fly_args(ready, tp, log, *fly_extra), timeout=timeout)
        time.sleep(0.3)  # let the mock log the last state change
    return proc, log


def _assert_log_intact(log: Path, **kw) -> None:
    traj = read_trajectory(log / "trajectory.csv")
    assert traj.t.size > 10 and np.all(np.diff(traj.t) > 0)
    assert_log_readable(log, **kw)  # every line of every CSV/JSONL file parses


def test_link_dropped_mid_avoidance_ends_in_hold(tmp_path: Path) -> None:
    proc, log = _fly_with(tmp_path, "--link-drop", "2.0:3.0")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "no position" in proc.stderr
    names = [e["event"] for e in _events(log)]
    assert "telemetry_stale" in names and "waiting_for_link" in names and "link_back" in names
    assert "mode=HOLD" in mock_states(log / "vehicle")[-1]
    _assert_log_intact(log)
    assert json.loads((log / "summary.json").read_text())["outcome"] == "failed"


def test_telemetry_frozen_brakes_then_holds(tmp_path: Path) -> None:
    proc, log = _fly_with(tmp_path, "--freeze-telemetry", "2.0:4.0")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    traj = read_trajectory(log / "trajectory.csv")
    rows = (log / "trajectory.csv").read_text().splitlines()[1:]
    modes = [r.split(",")[10] for r in rows]
    assert "brake_stale" in modes
    assert "mode=HOLD" in mock_states(log / "vehicle")[-1]
    assert traj.t[-1] < 4.0  # ended within the freeze, not after it
    assert "no position" in proc.stderr or "telemetry" in proc.stderr, proc.stderr
    _assert_log_intact(log, summary=True)


def test_tracks_stopped_mid_flight_ends_the_mission_in_hold(tmp_path: Path) -> None:
    proc, log = _fly_with(tmp_path, "--fault-at", '1.5:{"tracks_drop": 1.0}')
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "track feed silent" in proc.stderr
    assert "on the last tracks" in proc.stderr, proc.stderr  # a coast on the last picture
    coast = [e for e in _events(log) if e["event"] == "coast"]
    assert len(coast) == 1 and coast[0]["obstacles"] >= 1
    assert "mode=HOLD" in mock_states(log / "vehicle")[-1]
    _assert_log_intact(log)


def test_acks_delayed_beyond_retries_leave_the_vehicle_disarmed(tmp_path: Path) -> None:
    proc, log = _fly_with(tmp_path, "--ack-delay", "2.5", timeout=90)
    assert proc.returncode == 6, proc.stdout + proc.stderr
    assert "TIMEOUT" in proc.stderr
    assert mock_states(log / "vehicle")[-1].startswith("armed=False")


def test_corrupt_and_dropped_tracks_still_fly(tmp_path: Path) -> None:
    proc, log = _fly_with(tmp_path, "--tracks-corrupt", "0.3", "--tracks-drop", "0.2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    tracks = json.loads((log / "summary.json").read_text())["tracks"]
    assert tracks["dropped"] > 0 and tracks["tracks_ok"] > 0
    _assert_log_intact(log, summary=True)


def test_sigkill_mid_flight_holds_the_log_survives_and_a_restart_keeps_off(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp) as ready:
        proc = subprocess.Popen(fly_args(ready, tp, log, "--on-exit", "land"),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _wait_rows(log / "trajectory.csv", 60, timeout=60)
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            time.sleep(2.5)  # PX4 (and the mock): offboard setpoints lost for 1 s -> Hold
        finally:
            if proc.poll() is None:
                proc.kill()
        states = mock_states(log / "vehicle")
        assert "mode=HOLD" in states[-1] and "landed=IN_AIR" in states[-1], states[-3:]
        # A restarted service (systemd Restart=) must not take the vehicle back by itself.
        again = run(fly_args(ready, tp, tmp_path / "log2"), timeout=60)
        time.sleep(0.3)
    assert again.returncode == 9, again.stdout + again.stderr
    assert "already armed" in again.stderr
    assert mock_states(log / "vehicle")[len(states):] == []  # no arm, no offboard, no mode change
    _assert_log_intact(log, summary=False)
