"""A route whose first waypoint is on the ground climbs in offboard (PX4 ignores horizontal
setpoints while landed and lifts off only for a clear climb): flown on the built-in mock."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.mockjudge import MOCK_GOAL_SLACK
from vosc_mission.mission import load_mission
from vosc_mission.service import safety
from vosc_mission.sim.metrics import judge_run, read_trajectory

ROOT = Path(__file__).resolve().parents[2]


def test_liftoff_asks_straight_up_within_limits() -> None:
    shallow = np.array([1.23, 1.23, 0.24])  # the indoor mission's first command: 0.24 m/s up
    out = safety.liftoff(shallow, max_speed=2.0)
    assert out[0] == 0.0 and out[1] == 0.0 and out[2] == pytest.approx(safety.LIFTOFF_CLIMB)
    assert safety.liftoff(np.array([0.0, 0.0, 1.5]), 2.0)[2] == pytest.approx(1.5)
    assert safety.liftoff(np.array([0.0, 0.0, 0.0]), 0.4)[2] == pytest.approx(0.4)


@pytest.mark.e2e
def test_ground_start_route_lifts_off_and_reaches_the_goal(tmp_path: Path) -> None:
    mission_path = ROOT / "missions" / "paper_random_indoor.yaml"  # starts at z = 0.1 m
    log = tmp_path / "log"
    proc = subprocess.run(
        [sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(mission_path),
         "--log", str(log), "--on-exit", "hold"],
        capture_output=True, text=True, timeout=180,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    mission = load_mission(mission_path)
    truth = read_trajectory(log / "vehicle" / "trajectory.csv")
    assert truth.position[:, 2].max() > 0.5  # it left the ground
    verdict = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv", mission,
                        goal_slack=MOCK_GOAL_SLACK)
    assert verdict.reached_goal and not verdict.contact, verdict
