"""`vosc fly-mission` on a route that ends where it starts, against the mock vehicle
through the real MAVSDK (own ports): the whole route is flown before the goal counts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.e2e.test_fly_mission import ROOT, fly_args, free_udp_port, mock_vehicle, run

pytestmark = pytest.mark.e2e

MISSION = ROOT / "tests" / "data" / "fly_e2e_out_and_back.yaml"


def test_out_and_back_is_flown_in_full_before_the_goal(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, mission=MISSION) as ready:
        proc = run(fly_args(ready, tp, log, "--on-exit", "hold", mission=MISSION),
                   timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((log / "summary.json").read_text())
    assert summary["goal_reached"] is True
    wps = summary["waypoints"]
    assert [w["status"] for w in wps] == ["passed"] * 3, wps
    times = [w["t_s"] for w in wps]
    assert times[0] < times[1] < times[2]
    assert times[1] > 2.0  # 12 m away at up to 4 m/s from rest
    assert summary["mission_time_s"] >= times[2] > 5.0  # out and back, not done at the start
