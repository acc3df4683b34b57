"""No flight log is ever overwritten: `fly-mission --log DIR` and `simulate --out DIR` refuse
a DIR that already holds one (exit 2, one line naming the directory, files untouched)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vosc_mission.commands.fly import fly_cmd
from vosc_mission.service.flightlog import LOG_FILES, FlightLog, existing_flight_log

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "tests" / "data" / "fly_e2e.yaml"


def _fly(log_dir: Path) -> int:
    # connect to a port nobody listens on: if the guard failed, this would be exit 4, not 2
    return fly_cmd(mission=MISSION, connect="udpout://127.0.0.1:9", tracks="udp://127.0.0.1:0",
                   log_dir=log_dir, rate=50.0, on_exit="hold", planner="vosc",
                   connect_timeout=0.5, timeout=None)


@pytest.mark.parametrize("name", ["events.jsonl", "summary.json", "trajectory.csv"])
def test_fly_mission_refuses_a_directory_holding_a_flight_log(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    log = tmp_path / "flight one"
    log.mkdir()
    (log / name).write_text("precious\n")
    assert _fly(log) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(log) in err[0] and "already holds a flight log" in err[0], err
    assert (log / name).read_text() == "precious\n"
    assert sorted(p.name for p in log.iterdir()) == [name]  # nothing else written either


def test_an_empty_or_unrelated_directory_is_accepted(tmp_path: Path) -> None:
    log = tmp_path / "log"
    log.mkdir()
    (log / "notes.txt").write_text("x")  # e.g. the launcher's own files
    assert existing_flight_log(log) is None
    assert existing_flight_log(tmp_path / "missing") is None
    FlightLog(log).close()
    assert {"events.jsonl", "trajectory.csv"} <= {p.name for p in log.iterdir()}


def test_flight_log_class_refuses_to_reopen_a_log(tmp_path: Path) -> None:
    FlightLog(tmp_path).close()
    assert all((tmp_path / name).is_file() for name in LOG_FILES if name != "summary.json")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(FileExistsError):
        FlightLog(tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_simulate_refuses_to_write_over_a_flight_log(tmp_path: Path) -> None:
    FlightLog(tmp_path).close()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    proc = subprocess.run([sys.executable, "-m", "vosc_mission.cli", "simulate", str(MISSION),
                           "--out", str(tmp_path), "-q"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(tmp_path) in lines[0], proc.stderr
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
