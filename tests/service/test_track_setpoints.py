"""Track setpoints: new tracks between two slots are answered by one extra setpoint at
once, rate-bounded, through the same setpoint step (its acceleration limit held on the
shorter interval), and the slot grid goes on."""

from __future__ import annotations

import asyncio
import csv
import socket
import time
from pathlib import Path

import numpy as np

from tests.fakes import MISSION_YAML, FakeLink, GoalPlanner
from vosc_mission.mission import load_mission
from vosc_mission.service.config import ServiceConfig
from vosc_mission.service.deadline import TRIGGER_GAP_S
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService
from vosc_mission.tracks import Track, encode_message

MAX_ACCEL = 3.0  # m/s^2, MISSION_YAML's


def _fly_with_tracks(tmp_path: Path, period_s: float, count: int) -> tuple[dict, list[dict]]:
    link = FakeLink()
    port: dict = {}

    async def sender():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(count):
                tr = Track("o", time.time(), np.array([3.0, 4.0, 1.0]), 0.5)
                s.sendto(encode_message([tr], time.time()), ("127.0.0.1", port["port"]))
                await asyncio.sleep(period_s)

    link.after_offboard(sender)
    mpath = tmp_path / "m.yaml"
    mpath.write_text(MISSION_YAML)
    receiver = TrackReceiver("127.0.0.1", 0)
    _, port["port"] = receiver.bind()
    config = ServiceConfig(connect_url="udpout://x:1", log_dir=tmp_path / "log", on_exit="hold",
                           tracks_timeout=0.0, mission_timeout=1.5)
    # a planner always asking for 100 m/s: every setpoint is shaped by the acceleration limit
    planner = GoalPlanner([4, 0, 1], velocity=[100.0, 0, 0])

    async def main():
        service = FlightService(load_mission(mpath), config, link, receiver, planner,
                                FlightLog(tmp_path / "log"))
        try:
            return await service.run()
        finally:
            await link.close()

    result = asyncio.run(main())
    with (tmp_path / "log" / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return result.summary, rows


def test_new_tracks_get_a_bounded_setpoint_at_once(tmp_path: Path) -> None:
    summary, rows = _fly_with_tracks(tmp_path, 0.05, 30)  # a 20 Hz feed against 50 Hz slots
    by = [r["sent_by"] for r in rows]
    assert set(by) <= {"slot", "track"}
    n_track = by.count("track")
    assert n_track > 0
    assert summary["track_setpoints"] == n_track
    # at most one track setpoint between two slots
    assert "track,track" not in ",".join(by)
    sent = np.array([float(r["sent_unix"]) for r in rows])
    assert float(np.min(np.diff(sent))) >= TRIGGER_GAP_S - 2e-4
    # every track setpoint answered the datagrams it took in
    assert all(r["track_latency_ms"] != "" for r in rows if r["sent_by"] == "track")
    # the acceleration limit holds over every interval that has a track setpoint at one end
    cmd = np.array([[float(r[k]) for k in ("cmd_vx", "cmd_vy", "cmd_vz")] for r in rows])
    dv = np.linalg.norm(np.diff(cmd, axis=0), axis=1)
    dt = np.diff(sent)
    touched = np.array([a == "track" or b == "track" for a, b in zip(by, by[1:], strict=False)])
    assert touched.any()
    assert np.all(dv[touched] <= MAX_ACCEL * dt[touched] + 1e-3), (dv[touched], dt[touched])
    # the slot grid went on: slots every period, as many as without tracks
    slots = sent[[b == "slot" for b in by]]
    assert abs(float(np.median(np.diff(slots))) - 0.02) < 0.002


def test_without_tracks_every_setpoint_is_a_slot(tmp_path: Path) -> None:
    summary, rows = _fly_with_tracks(tmp_path, 0.05, 0)
    assert {r["sent_by"] for r in rows} == {"slot"}
    assert summary["track_setpoints"] == 0
