"""The fly-mission loop against an in-process fake vehicle: failsafes, clamps, exit codes.

The fake implements the VehicleLink protocol with a point mass (core.plant) stepped by an
asyncio task, so these runs take a few seconds and need no MAVLink.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.fakes import MISSION_YAML, FakeLink, GoalPlanner, fly
from vosc_mission.core.frames import ned_to_enu
from vosc_mission.mission import load_mission
from vosc_mission.service.config import ExitCode, ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService


@pytest.mark.slow
def test_flies_to_the_goal_and_holds(tmp_path: Path) -> None:
    link = FakeLink()
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1]))
    assert result.code == ExitCode.OK, result.reason
    assert np.linalg.norm(ned_to_enu(link.pos) - [4, 0, 1]) < 0.6
    assert link.commands == ["arm", "takeoff", "offboard_start", "offboard_stop"]
    assert result.summary["setpoints"] > 50


def test_setpoints_are_clamped_to_speed_and_acceleration(tmp_path: Path) -> None:
    link = FakeLink()
    result, _ = fly(tmp_path, link, GoalPlanner([4, 0, 1], velocity=[100.0, 0, 0]),
                    mission_timeout=1.0)
    assert result.code == ExitCode.FAILED  # never reaches the goal "done" in 1 s
    sent = np.array([v for _, v in link.setpoints[3:]])  # after the priming zeros
    times = np.array([t for t, _ in link.setpoints[3:]])
    assert np.all(np.linalg.norm(sent, axis=1) <= 3.0 + 1e-9)
    dv = np.linalg.norm(np.diff(sent, axis=0), axis=1)
    dt = np.diff(times)
    assert np.all(dv <= 3.0 * np.maximum(dt, 0.04) + 1e-6)


def test_acceleration_clamp_lets_the_whole_max_accel_through(tmp_path: Path) -> None:
    """The clamp measures from one send to the next: planning a few ms ahead of the send
    must not shrink the allowed change (it held braking to ~65 % of max_accel, and the
    planner, which assumes all of it, then ran into a sphere: experiment 1 on the mock)."""
    link = FakeLink()
    result, _ = fly(tmp_path, link, GoalPlanner([4, 0, 1], velocity=[100.0, 0, 0],
                                                compute_s=0.006), mission_timeout=1.5)
    sent = np.array([v for _, v in link.setpoints[3:]])
    speed = np.linalg.norm(sent, axis=1)
    dv = np.linalg.norm(np.diff(sent, axis=0), axis=1)
    ramp = dv[(speed[1:] < 2.8) & (speed[1:] > 0.2)]  # accelerating towards 3 m/s
    assert len(ramp) >= 20, len(ramp)
    period = 1.0 / 50.0
    assert float(np.median(ramp)) >= 0.9 * 3.0 * period, float(np.median(ramp))


def test_geofence_limits_the_velocity_at_the_wall(tmp_path: Path) -> None:
    text = MISSION_YAML.replace("  - [4, 0, 1]\n", "  - [3, 0, 1]\n") + (
        "geofence: {min: [-1, -5, -1], max: [3.2, 5, 10]}\n")
    link = FakeLink()
    result, _ = fly(tmp_path, link, GoalPlanner([20, 0, 1], velocity=[3.0, 0, 0]),
                    text, mission_timeout=2.5)
    assert result.code == ExitCode.FAILED
    x = ned_to_enu(link.pos)[0]
    assert 2.5 < x < 3.2


def test_planner_hang_trips_the_watchdog_brake_then_hold(tmp_path: Path) -> None:
    link = FakeLink()
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1], speed=0.5, hang_at=0.3))
    assert result.code == ExitCode.FAILED and "watchdog" in result.reason
    assert link.thread_brakes >= 1 and link.thread_holds == 1
    text = "\n".join(events)
    assert "watchdog_brake" in text and "watchdog_hold" in text


def test_planner_errors_brake_then_abort(tmp_path: Path) -> None:
    link = FakeLink()
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1], raise_always=True))
    assert result.code == ExitCode.FAILED and "planner keeps failing" in result.reason
    assert all(np.allclose(v, 0.0) for _, v in link.setpoints)
    assert "planner_error" in "\n".join(events)


@pytest.mark.slow
def test_brief_telemetry_freeze_brakes_and_resumes(tmp_path: Path) -> None:
    link = FakeLink()
    planner = GoalPlanner([4, 0, 1], speed=2.0)


    async def freezer():
        await asyncio.sleep(0.3)
        link.frozen_until = time.monotonic() + 0.6

    link.after_offboard(freezer)
    result, events = fly(tmp_path, link, planner)
    assert result.code == ExitCode.OK, result.reason
    assert "telemetry_stale" in "\n".join(events)


def test_lost_telemetry_holds_and_aborts(tmp_path: Path) -> None:
    link = FakeLink()

    async def freezer():
        await asyncio.sleep(0.5)
        link.frozen_until = math.inf

    link.after_offboard(freezer)
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1], speed=0.5), link_wait=0.5)
    assert result.code == ExitCode.FAILED and "no position" in result.reason
    assert "link_not_back" in "\n".join(events)
    assert "offboard_stop" in link.commands  # back to Hold
    zeros = [v for _, v in link.setpoints[-10:]]
    assert all(np.allclose(v, 0.0) for v in zeros)  # braked before the hold


def test_vehicle_leaving_offboard_is_not_fought(tmp_path: Path) -> None:
    link = FakeLink()

    async def pilot():
        await asyncio.sleep(1.5)
        link.mode = "POSCTL"  # the pilot took over

    link.after_offboard(pilot)
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1], speed=0.5), on_exit="land")
    assert result.code == ExitCode.FAILED and "left offboard" in result.reason
    assert link.commands == ["arm", "takeoff", "offboard_start"]  # no stop, land or hold
    assert "vehicle_left_as_is" in "\n".join(events)


def test_offboard_shown_late_is_not_a_takeover(tmp_path: Path) -> None:
    link = FakeLink()
    link.offboard_shows_after = 0.9  # PX4 SITL shows OFFBOARD 0.45-1.0 s after the ack
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1]))
    assert result.code == ExitCode.OK, result.reason
    started = [json.loads(e) for e in events if '"offboard_started"' in e]
    assert started and started[0]["confirmed_after_s"] >= 0.85


def test_offboard_never_shown_is_refused(tmp_path: Path) -> None:
    link = FakeLink()
    link.offboard_shows_after = 60.0
    result, _ = fly(tmp_path, link, GoalPlanner([4, 0, 1]))
    assert result.code == ExitCode.OFFBOARD_DENIED and "still reports HOLD" in result.reason


def test_flying_through_a_virtual_obstacle_is_never_ok(tmp_path: Path) -> None:
    from vosc_mission.core.world import World
    from vosc_mission.service.virtual import VirtualObstacles

    world = World.free(("post",), [[2.0, 0.0, 1.0]], [[0.0, 0.0, 0.0]], [0.5])
    link = FakeLink()
    # the goal planner ignores obstacles: it flies straight through the post
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1]),
                         virtual=lambda d: VirtualObstacles(world, d / "virtual_obstacles.csv"))
    assert result.code == ExitCode.FAILED
    assert result.reason.startswith("CONTACT with post at t = ")
    s = result.summary
    assert s["contact"] is True and s["closest_obstacle"] == "post" and s["min_clearance_m"] < 0
    assert s["closest_approach"]["post"]["source"] == "virtual"
    truth = (tmp_path / "log" / "virtual_obstacles.csv").read_text().splitlines()
    assert truth[0] == "t,id,x,y,z,radius" and len(truth) > 50


def test_log_tells_known_obstacles_from_sensed_ones(tmp_path: Path) -> None:
    import csv

    from vosc_mission.core.world import World
    from vosc_mission.service.virtual import VirtualObstacles

    # one post beside the route within the 10 m sensing range, one far outside it
    world = World.free(("near", "far"), [[2.0, 3.0, 1.0], [2.0, 50.0, 1.0]], np.zeros((2, 3)),
                       [0.5, 0.5])
    result, _ = fly(tmp_path, FakeLink(), GoalPlanner([4, 0, 1]),
                    virtual=lambda d: VirtualObstacles(world, d / "virtual_obstacles.csv"))
    assert result.code == ExitCode.OK, result.reason
    with (tmp_path / "log" / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(r["tracks"] == "2" and r["sensed"] == "1" for r in rows)


@pytest.mark.parametrize(
    ("kwargs", "code", "commands"),
    [
        ({"connect_ok": False}, ExitCode.CONNECT_TIMEOUT, []),
        ({"refuse_arm": True}, ExitCode.ARM_DENIED, ["arm"]),
        ({"refuse_offboard": True}, ExitCode.OFFBOARD_DENIED, ["arm", "takeoff", "offboard_start"]),
        ({"start_armed": True}, ExitCode.ALREADY_ARMED, []),
    ],
)
def test_refusals_have_distinct_exit_codes_and_leave_the_vehicle_safe(tmp_path, kwargs, code, commands):
    link = FakeLink(**kwargs)
    result, _ = fly(tmp_path, link, GoalPlanner([4, 0, 1]))
    assert result.code == code, result.reason
    assert link.commands == commands
    assert result.summary["exit_code"] == int(code)


@pytest.mark.slow  # covered end to end by tests/e2e/test_fly_mission.py
def test_sigterm_stops_offboard_and_lands(tmp_path: Path) -> None:
    link = FakeLink()

    async def killer():
        await asyncio.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)

    link.after_offboard(killer)
    result, events = fly(tmp_path, link, GoalPlanner([4, 0, 1], speed=0.5), on_exit="land")
    assert result.code == ExitCode.INTERRUPTED
    assert link.commands[-2:] == ["offboard_stop", "land"]
    assert not link.in_air and not link.armed
    text = "\n".join(events)
    assert '"signal"' in text and "landed" in text


@pytest.mark.slow  # covered end to end by tests/e2e/test_fly_mission.py
def test_track_datagrams_reach_the_planner_as_obstacles(tmp_path: Path) -> None:
    from vosc_mission.tracks import Track, encode_message

    seen: list[int] = []

    class Recording(GoalPlanner):
        def plan(self, t, position, velocity, obstacles):
            seen.append(len(obstacles))
            return super().plan(t, position, velocity, obstacles)

    link = FakeLink()
    port_holder: dict = {}

    async def sender():
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(20):
                tr = Track("o", time.time(), np.array([3.0, 2.0, 1.0]), 0.5)
                s.sendto(encode_message([tr], time.time()), ("127.0.0.1", port_holder["port"]))
                s.sendto(b"garbage", ("127.0.0.1", port_holder["port"]))
                await asyncio.sleep(0.02)

    link.after_offboard(sender)
    mpath = tmp_path / "m.yaml"
    mpath.write_text(MISSION_YAML)
    receiver = TrackReceiver("127.0.0.1", 0)
    _, port_holder["port"] = receiver.bind()
    mission = load_mission(mpath)
    config = ServiceConfig(connect_url="udpout://x:1", log_dir=tmp_path / "log", on_exit="hold",
                           tracks_timeout=0.0)

    async def main():
        service = FlightService(mission, config, link, receiver, Recording([6, 0, 0], speed=1.0),
                                FlightLog(tmp_path / "log"))
        try:
            return await service.run()
        finally:
            await link.close()

    result = asyncio.run(main())
    assert result.code == ExitCode.OK, result.reason
    assert max(seen) == 1
    tracks = result.summary["tracks"]
    assert tracks["drop_json"] > 0 and tracks["tracks_ok"] > 0
    assert result.summary["track_to_setpoint"]["n"] > 0
    rows = (tmp_path / "log" / "obstacles.csv").read_text().splitlines()
    assert len(rows) > 1 and rows[1].split(",")[1] == "o"



class _SeenCovariance(GoalPlanner):
    """The goal planner, remembering the covariance of every obstacle batch it was given."""

    def __init__(self, goal) -> None:
        super().__init__(goal)
        self.seen: list = []

    def plan(self, t, position, velocity, obstacles):
        if len(obstacles):
            self.seen.append(obstacles.covariance)
        return super().plan(t, position, velocity, obstacles)


@pytest.mark.parametrize("own_uncertainty", [True, False])
def test_the_autopilots_position_covariance_is_added_to_every_obstacle(
        tmp_path: Path, own_uncertainty: bool) -> None:
    """PX4 reports its position covariance in NED; the planner gets it in ENU, added to the
    obstacle's own (none here), unless the mission turns it off."""
    from vosc_mission.core.world import World
    from vosc_mission.service.virtual import VirtualObstacles

    world = World.free(("side",), [[2.0, 3.0, 1.0]], [[0.0, 0.0, 0.0]], [0.5])
    link = FakeLink()
    ned = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.002], [0.0, 0.002, 0.01]])
    link.pos_cov = ned
    planner = _SeenCovariance([4, 0, 1])
    text = MISSION_YAML + f"planner: {{avoid: {{own_uncertainty: {str(own_uncertainty).lower()}}}}}\n"
    result, events = fly(tmp_path, link, planner, text,
                         virtual=lambda d: VirtualObstacles(world, d / "virtual_obstacles.csv"))
    assert result.code == ExitCode.OK, result.reason
    assert planner.seen
    if not own_uncertainty:  # the virtual obstacle is known exactly: zeros, never PX4's
        assert all(c is None or not np.any(c) for c in planner.seen)
        assert not any('"own_covariance"' in e for e in events)
        return
    # ENU: east = NED's second axis, north = its first, up = minus down
    enu = np.array([[0.09, 0.01, -0.002], [0.01, 0.04, 0.0], [-0.002, 0.0, 0.01]])
    assert all(np.allclose(c[0], enu) for c in planner.seen)
    logged = [json.loads(e) for e in events if '"own_covariance"' in e]
    assert len(logged) == 1 and logged[0]["sigma_east_m"] == 0.3


def test_pose_covariance_of_px4s_odometry_reads_as_the_position_block() -> None:
    """The upper triangle PX4 sent on SIH (one sample), and what is refused."""
    from vosc_mission.vehicle.mavsdk_link import position_covariance

    upper = [0.0568, 0.001, 0.002, 0.0, 0.0, 0.0, 0.0567, 0.003, 0.0, 0.0, 0.0, 0.0044,
             0.0, 0.0, 0.0, 0.00039, 0.0, 0.0, 0.00039, 0.0, 0.0346]
    cov = position_covariance(upper)
    assert np.allclose(cov, [[0.0568, 0.001, 0.002], [0.001, 0.0567, 0.003],
                             [0.002, 0.003, 0.0044]])
    assert position_covariance([math.nan] + upper[1:]) is None  # MAVLink's "unknown"
    assert position_covariance(upper[:6]) is None
    bad = list(upper)
    bad[1] = 1.0  # |xy| > sqrt(xx yy): not a covariance
    assert position_covariance(bad) is None
