"""Track stamps from the future or the far past (docs/robustness.md): such tracks are dropped and
counted, and a feed that only brings such tracks does not count as alive, so the service
ends the mission (Hold, exit 3, saying why) instead of flying blind."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from tests.fakes import MISSION_YAML, FakeLink, GoalPlanner
from vosc_mission.core.tracking import TrackingParams, TrackTable
from vosc_mission.mission import load_mission
from vosc_mission.service.config import ExitCode, ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackIntake, TrackReceiver
from vosc_mission.service.runner import FlightService
from vosc_mission.tracks import Track, encode_message


def _msg(stamps: list[float], msg_stamp: float) -> bytes:
    return encode_message([Track(f"t{k}", s, np.array([1.0, 2.0, 3.0]), 0.5) for k, s in enumerate(stamps)],
                          msg_stamp)


def _intake() -> TrackIntake:
    receiver = TrackReceiver("127.0.0.1", 0, queue_max=1000)
    return TrackIntake(receiver, TrackTable(TrackingParams(capacity=64, max_age=1.0)),
                       max_age=1.0, max_future=0.25)


@pytest.mark.parametrize("offset", [-5.0, -3600.0, -1.7e9, 0.3, 60.0, 1e9])
def test_tracks_off_the_clock_are_dropped_and_do_not_keep_the_feed_alive(offset: float) -> None:
    intake = _intake()
    now = time.time()
    stamp = max(now + offset, 0.001)
    intake.receiver.push(_msg([stamp, stamp], stamp), now)
    assert intake.process(1.0) == 0
    c = intake.counters
    assert c["drop_stale" if offset < 0 else "drop_future"] == 2
    assert intake.last_ok is None and intake.last_heard == now
    assert len(intake.table) == 0


def test_a_heartbeat_or_one_current_track_keeps_the_feed_alive() -> None:
    intake = _intake()
    now = time.time()
    intake.receiver.push(encode_message([], now), now)
    intake.process(1.0)
    assert intake.last_ok == now
    intake.receiver.push(_msg([now - 30.0, now], now), now + 0.1)
    assert intake.process(1.0) == 1
    assert intake.last_ok == now + 0.1 and intake.counters["drop_stale"] == 1


def test_duplicate_ids_and_repeated_datagrams_are_counted_not_doubled() -> None:
    intake = _intake()
    now = time.time()
    same = encode_message([Track("a", now, np.array([1.0, 0, 0]), 0.5),
                           Track("a", now, np.array([9.0, 0, 0]), 0.5)], now)
    intake.receiver.push(same, now)
    intake.receiver.push(same, now)  # the same datagram again (a replay or a duplicate)
    assert intake.process(1.0) == 1
    assert intake.counters["drop_out_of_order"] == 3
    assert intake.table.obstacles(now).ids == ("a",)


def test_a_feed_with_a_wrong_clock_ends_the_mission_saying_why(tmp_path: Path) -> None:
    """The perception stack's clock is 10 s behind: every track is stale. The service
    must not fly on as if nothing were there."""
    link = FakeLink()
    port: dict = {}

    async def sender():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while True:
                old = time.time() - 10.0
                s.sendto(_msg([old], old), ("127.0.0.1", port["port"]))
                await asyncio.sleep(0.05)

    link.after_offboard(sender)
    mpath = tmp_path / "m.yaml"
    mpath.write_text(MISSION_YAML)
    receiver = TrackReceiver("127.0.0.1", 0)
    _, port["port"] = receiver.bind()
    config = ServiceConfig(connect_url="udpout://x:1", log_dir=tmp_path / "log", on_exit="hold",
                           tracks_timeout=1.0)

    async def main():
        service = FlightService(load_mission(mpath), config, link, receiver,
                                GoalPlanner([4, 0, 1], speed=0.5), FlightLog(tmp_path / "log"))
        try:
            return await service.run()
        finally:
            await link.close()

    result = asyncio.run(main())
    assert result.code == ExitCode.FAILED, result.reason
    assert "stale or from the future" in result.reason, result.reason
    assert result.summary["tracks"]["drop_stale"] > 0
    assert link.mode == "HOLD"
    events = [json.loads(x) for x in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "track_counters" and e.get("drop_stale") for e in events)


@pytest.mark.parametrize(("offset", "counter"), [(-5.0, "heartbeat_stale"), (-1.7e9, "heartbeat_stale"),
                                                 (30.0, "heartbeat_future")])
def test_a_heartbeat_off_the_clock_does_not_keep_the_feed_alive(offset: float, counter: str) -> None:
    intake = _intake()
    now = time.time()
    intake.receiver.push(encode_message([], now + offset), now)
    intake.process(1.0)
    assert intake.counters[counter] == 1
    assert intake.last_ok is None and intake.last_heard == now


def test_decode_keeps_the_message_stamp() -> None:
    from vosc_mission.tracks import decode_message

    assert decode_message(encode_message([], 1234.5)).stamp == 1234.5
    got = decode_message(_msg([1.0], 2.0))
    assert isinstance(got, list) and len(got) == 1 and got.stamp == 2.0  # still a list
