"""A planner that never makes its period, by more than the command latency the planner
allows for (avoid.latency): the service brakes every late cycle and, after
MAX_LATE_DECISIONS in a row, ends the mission saying so (Hold, exit 3)."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from tests.fakes import FakeLink, GoalPlanner, fly
from vosc_mission.service.config import ExitCode
from vosc_mission.service.runner import MAX_LATE_DECISIONS


class LatePlanner(GoalPlanner):
    """GoalPlanner whose decisions take `sleep_s` from mission time `at` on."""

    def __init__(self, *args, at: float, sleep_s: float, **kw) -> None:
        super().__init__(*args, **kw)
        self.at, self.sleep_s = at, sleep_s

    def plan(self, t, position, velocity, obstacles):
        decision = super().plan(t, position, velocity, obstacles)
        if t >= self.at:
            time.sleep(self.sleep_s)
        return decision


def test_a_planner_always_over_its_period_ends_the_mission_in_hold(tmp_path: Path) -> None:
    link = FakeLink()
    result, events = fly(tmp_path, link, LatePlanner([4, 0, 1], speed=0.5, at=0.3, sleep_s=0.11))
    assert result.code == ExitCode.FAILED and "planner too slow" in result.reason, result.reason
    late = [json.loads(e) for e in events if '"late_decision"' in e]
    assert late and all(e["plan_ms"] > 100.0 and not e["flown"] for e in late)
    # every setpoint from the first late decision on was a brake
    with (tmp_path / "log" / "trajectory.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    after = [r for r in rows if float(r["t"]) >= late[0]["t"]]
    assert sum(r["mode"] == "brake_late" for r in after) >= MAX_LATE_DECISIONS - 1
    # (a blocked loop also lets the fake's telemetry age: brake_stale cycles in between)
    assert all(r["mode"].startswith("brake") for r in after), {r["mode"] for r in after}
    assert all(np.allclose([float(r[k]) for k in ("cmd_vx", "cmd_vy", "cmd_vz")], 0.0) for r in after)
    assert link.mode == "HOLD" and link.thread_holds == 0  # the loop ended it, not the watchdog
    assert MAX_LATE_DECISIONS * 0.02 <= result.summary["mission_time_s"] - 0.3 < 10.0
