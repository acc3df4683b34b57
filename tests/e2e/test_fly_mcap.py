"""`vosc fly-mission` on the built-in mock writes flight.mcap: the `mcap` reader finds the
channels and the same messages as the CSV/JSONL flight log (tests/mcapcheck.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.mcapcheck import check_run
from vosc_mission.viz.recorder import RECORD_HZ

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "tests" / "data" / "fly_e2e.yaml"


def test_fly_mission_writes_flight_mcap_matching_the_csvs(tmp_path: Path) -> None:
    log = tmp_path / "log"
    proc = subprocess.run([sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(MISSION),
                           "--log", str(log), "--quiet"], capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = check_run(log, service=True, scene_period=1.0 / RECORD_HZ)  # no live view: 2 Hz
    summary = json.loads((log / "summary.json").read_text())
    assert len(m["messages"]["/vehicle/state"]) == summary["setpoints"] > 100
    assert len(m["messages"]["/tracks"]) > 0 and len(m["messages"]["/obstacles"]) > 0
    names = [e["event"] for e in m["messages"]["/events"]]
    assert names[0] == "start" and "goal_reached" in names and "mcap_failed" not in names
    print("\nflight.mcap:", {t: len(v) for t, v in m["messages"].items()},
          (log / "flight.mcap").stat().st_size, "bytes; jitter", summary["interval_jitter"])
