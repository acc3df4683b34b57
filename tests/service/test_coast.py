"""Perception lost mid-flight: the service flies on the last obstacle picture (predicted at
constant velocity) until the vehicle can stop clear of it, at most `tracks_coast` seconds,
then ends the mission (Hold, exit 3) saying how the coast ended."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path

import numpy as np

from tests.fakes import FakeLink, GoalPlanner, fly
from vosc_mission.service.config import ExitCode
from vosc_mission.tracks import Track, encode_message

FEED_S = 1.0  # s the feed runs once offboard starts, then it stops
COAST_S = 3.0  # s, ServiceConfig.tracks_coast


class SeeingPlanner(GoalPlanner):
    """GoalPlanner that records the obstacles it was given: (mission s, ENU positions)."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.seen: list[tuple[float, np.ndarray]] = []

    def plan(self, t, position, velocity, obstacles):
        self.seen.append((t, np.array(obstacles.position, float)))
        return super().plan(t, position, velocity, obstacles)


def _fly_then_lose_the_feed(tmp_path: Path, start: list[float], velocity: list[float]):
    """One obstacle track at `start` (ENU m) moving at `velocity` (m/s), sent at 20 Hz
    for FEED_S; the vehicle flies to [4, 0, 1] at 0.5 m/s. The result, the events and
    the planner."""

    async def sender(port: int) -> None:
        t0 = time.time()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while (now := time.time()) - t0 < FEED_S:
                p = np.array(start) + np.array(velocity) * (now - t0)
                tr = Track("o", now, p, 0.5, velocity=np.array(velocity, float))
                s.sendto(encode_message([tr], now), ("127.0.0.1", port))
                await asyncio.sleep(0.05)

    planner = SeeingPlanner([4, 0, 1], speed=0.5)
    result, lines = fly(tmp_path, FakeLink(), planner, sender=sender, tracks_timeout=1.0,
                        tracks_coast=COAST_S, mission_timeout=20.0)
    return result, [json.loads(x) for x in lines], planner


def test_a_far_obstacle_ends_the_coast_at_once(tmp_path: Path) -> None:
    result, events, _ = _fly_then_lose_the_feed(tmp_path, [2.0, 9.0, 1.0], [0.0, 0.0, 0.0])
    assert result.code == ExitCode.FAILED, result.reason
    assert "perception lost" in result.reason
    assert "ended after 0.0 s on the last tracks, clear of every one" in result.reason
    coast = [e for e in events if e["event"] == "coast"]
    assert len(coast) == 1 and coast[0]["obstacles"] == 1


def test_an_incoming_obstacle_is_flown_around_for_the_whole_coast(tmp_path: Path) -> None:
    # crossing the route (x = 2 m) towards the vehicle at 1 m/s: never clear to stop
    result, events, planner = _fly_then_lose_the_feed(tmp_path, [2.0, 7.0, 1.0], [0.0, -1.0, 0.0])
    assert result.code == ExitCode.FAILED, result.reason
    assert f"ended after {COAST_S:.1f} s on the last tracks, not yet clear" in result.reason
    assert "nearest o at clearance" in result.reason
    began = next(e["t"] for e in events if e["event"] == "coast")
    assert began > FEED_S
    # while coasting the planner was given the obstacle moved on at its velocity
    during = [(t, p) for t, p in planner.seen if t >= began and len(p)]
    assert during and during[-1][0] - began > COAST_S - 0.2
    moved = during[0][1][0, 1] - during[-1][1][0, 1]
    assert abs(moved - (during[-1][0] - during[0][0])) < 0.3  # 1 m/s towards -y


def test_a_coast_out_of_range_is_refused_in_one_line(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from vosc_mission.cli import app

    mission = Path(__file__).resolve().parents[2] / "missions" / "paper_single_dynamic.yaml"
    result = CliRunner().invoke(app, ["fly-mission", str(mission), "--tracks-coast", "-1",
                                      "--log", str(tmp_path / "log")])
    assert result.exit_code == 2, result.output
    assert result.stderr.strip() == "vosc fly-mission: --tracks-coast: -1 s outside [0, 60]"
