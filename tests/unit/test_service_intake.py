"""Track intake (UDP listener + budgeted decoder), setpoint shaping and the flight log."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core.tracking import TrackingParams, TrackTable
from vosc_mission.service import safety
from vosc_mission.service.flightlog import FlightLog, stats_ms
from vosc_mission.service.receiver import FairQueue, TrackIntake, TrackReceiver, parse_udp_url
from vosc_mission.tracks import Track, encode_message


def _good(tid: str = "a", stamp: float | None = None, pos=(1.0, 2.0, 3.0)) -> bytes:
    now = time.time() if stamp is None else stamp
    return encode_message([Track(tid, now, np.array(pos, float), 0.5)], now)


async def _receive(datagrams: list[bytes], queue_max: int = 4096, settle: float = 0.2):
    receiver = TrackReceiver("127.0.0.1", 0, queue_max=queue_max)
    host, port = receiver.bind()
    loop = asyncio.get_running_loop()
    wakes = []
    receiver.on_arrival = lambda: wakes.append(time.time())
    receiver.attach(loop)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, (host, port))
    await asyncio.sleep(settle)
    return receiver, wakes


def test_datagrams_wake_the_loop_and_carry_kernel_arrival_times() -> None:
    async def main():
        t0 = time.time()
        receiver, wakes = await _receive([_good(), _good("b")])
        receiver.close()
        return t0, receiver, wakes

    t0, receiver, wakes = asyncio.run(main())
    assert wakes and len(receiver.queue) == 2
    while (item := receiver.queue.pop()) is not None:
        assert t0 - 0.01 <= item[1] <= time.time()


def test_oversize_datagrams_are_counted_and_not_queued() -> None:
    async def main():
        receiver, _ = await _receive([b"{" + b" " * 65_100 + b"}", _good()])
        receiver.close()
        return receiver

    receiver = asyncio.run(main())
    assert receiver.counters["oversize"] == 1 and len(receiver.queue) == 1


def test_the_queue_is_bounded_under_a_burst() -> None:
    async def main():
        receiver, _ = await _receive([b"junk"] * 3000, queue_max=100, settle=0.5)
        receiver.close()
        return receiver

    receiver = asyncio.run(main())
    assert len(receiver.queue) == 100
    assert receiver.counters["queue_full"] > 0
    c = receiver.counters  # every datagram is accounted for, in the kernel or by us
    assert c["queue_full"] + 100 == c["datagrams"]
    assert c["datagrams"] + c["kernel_dropped"] <= 3000


def _intake(max_age: float = 1.0, capacity: int = 64) -> TrackIntake:
    receiver = TrackReceiver("127.0.0.1", 0, queue_max=10_000)
    table = TrackTable(TrackingParams(capacity=capacity, max_age=max_age))
    return TrackIntake(receiver, table, max_age=max_age, max_future=0.25)


def test_intake_counts_every_refusal_by_reason_and_keeps_good_tracks() -> None:
    intake = _intake()
    now = time.time()
    for d in (b"{bad", b'{"v": 3}', _good("ok"), _good("future", stamp=now + 5.0),
              _good("old", stamp=now - 5.0),
              json.dumps({"v": 1, "frame": "local_enu", "stamp": now,
                          "tracks": [{"id": "n", "position": [0, 0, float("nan")], "radius": 1}]}).encode()):
        intake.receiver.push(d, now)
    assert intake.process(1.0) == 1
    c = intake.counters
    assert c["drop_json"] == 1 and c["drop_version"] == 1 and c["drop_non_finite"] == 1
    assert c["drop_future"] == 1 and c["drop_stale"] == 1 and c["tracks_ok"] == 1
    assert intake.table.obstacles(time.time()).ids == ("ok",)
    assert intake.answered() == [now] and intake.answered() == []
    assert intake.last_ok is not None


def test_a_message_of_peers_only_is_taken_but_is_not_the_perception_feed() -> None:
    """A fleet's peers reach the planner as tracks, but only perception keeps the feed
    alive: a peer that landed and went quiet must not end the mission as 'perception lost'."""
    intake = _intake()
    intake.peer_ids = frozenset({"b"})
    now = time.time()
    intake.receiver.push(_good("b"), now)
    assert intake.process(1.0) == 1
    assert intake.table.obstacles(time.time()).ids == ("b",)
    assert intake.last_ok is None and intake.last_heard is None
    intake.receiver.push(_good("obstacle"), now + 0.01)
    intake.process(1.0)
    assert intake.last_ok == now + 0.01


def test_intake_respects_its_time_budget() -> None:
    intake = _intake()
    now = time.time()
    for k in range(5000):
        intake.receiver.push(_good(f"t{k % 50}", stamp=now + k * 1e-6), now)
    t0 = time.perf_counter()
    intake.process(0.005)
    spent = time.perf_counter() - t0
    assert 0 < len(intake.receiver.queue) < 5000  # stopped early, the rest waits
    assert spent < 0.5  # one datagram past the budget at most (generous: shared machine)


def test_id_churn_keeps_the_table_bounded() -> None:
    intake = _intake(capacity=8)
    now = time.time()
    for k in range(2000):
        intake.receiver.push(_good(f"id{k}", stamp=now), now)
    while len(intake.receiver.queue):
        intake.process(1.0)
    assert len(intake.table) == 8 and intake.counters["evicted"] == 2000 - 8


def test_a_flooding_sender_cannot_crowd_out_a_well_behaved_one() -> None:
    q = FairQueue(max_items=50)
    for k in range(1000):
        q.push("flooder", b"junk%d" % k, float(k))
        if k % 100 == 0:
            q.push("perception", b"good%d" % k, float(k))
    assert len(q) == 50
    items = [q.pop() for _ in range(50)]
    assert q.pop() is None and len(q) == 0
    good = [d for d, _ in items if d.startswith(b"good")]
    assert len(good) == 10  # every datagram of the quiet sender survived
    assert items[0][0] == b"good0" and items[1][0].startswith(b"junk")  # round robin


def test_the_fair_queue_bounds_bytes_and_senders() -> None:
    q = FairQueue(max_items=1000, max_bytes=10_000, max_senders=4)
    for k in range(100):
        q.push(k % 10, b"x" * 500, 0.0)
    assert len(q) <= 20 and len(q._q) <= 4


def test_parse_udp_url() -> None:
    assert parse_udp_url("udp://127.0.0.1:14640") == ("127.0.0.1", 14640)
    assert parse_udp_url("udp://[::1]:5") == ("::1", 5)
    for bad in ("tcp://1.2.3.4:5", "udp://host", "udp://:5", "udp://h:x", "udp://h:70000"):
        with pytest.raises(ValueError):
            parse_udp_url(bad)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       st.lists(st.floats(-50, 50), min_size=3, max_size=3),
       st.floats(0.1, 20.0), st.floats(0.1, 10.0), st.floats(0.0, 0.1))
def test_speed_and_accel_clamps_hold(v, prev, vmax, amax, dt) -> None:
    v, prev = np.array(v), np.array(prev)
    out = safety.clamp_speed(v, vmax)
    assert np.linalg.norm(out) <= vmax * (1 + 1e-9)
    out2 = safety.clamp_accel(out, prev, dt, amax)
    assert np.linalg.norm(out2 - prev) <= amax * dt + 1e-9


def test_clamp_speed_refuses_non_finite() -> None:
    np.testing.assert_array_equal(safety.clamp_speed(np.array([np.nan, 1, 1]), 5.0), np.zeros(3))


def test_geofence_stops_inside_and_lets_back_in() -> None:
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 10.0])
    v = np.array([5.0, -5.0, 0.0])
    at_wall = safety.clamp_geofence(v, np.array([10.0, 0.0, 5.0]), lo, hi, 4.0)
    np.testing.assert_allclose(at_wall, [0.0, 0.0, 0.0])
    inside = safety.clamp_geofence(v, np.array([5.0, 5.0, 5.0]), lo, hi, 4.0)
    assert 0 < inside[0] <= 5.0 and -5.0 <= inside[1] < 0
    outside = safety.clamp_geofence(np.array([-1.0, 0, 0]), np.array([11.0, 5, 5]), lo, hi, 4.0)
    assert outside[0] == -1.0  # moving back in is allowed
    assert safety.outside_by(np.array([11.0, 5, 5]), lo, hi) == pytest.approx(1.0)
    assert safety.yaw_from_heading(0.0) == pytest.approx(90.0)  # ENU east = PX4 yaw 90
    assert safety.yaw_from_heading(90.0) == pytest.approx(0.0)  # ENU north = PX4 yaw 0


def test_flight_log_rows_are_flushed_and_json_is_strict(tmp_path) -> None:
    log = FlightLog(tmp_path)
    z = np.zeros(3)
    log.cycle(0.02, z, z, z, "track", 0, False, 0, 0.1, 90.0, z, 0, 1.0, 0.0, float("nan"), 1.0, "OFFBOARD")
    log.event("odd", 0.1, value=float("inf"), arr=np.arange(2))
    log.flush()
    rows = (tmp_path / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].split(",")[0] == "0.0200"
    ev = json.loads((tmp_path / "events.jsonl").read_text().splitlines()[-1])
    assert ev["value"] is None and ev["arr"] == [0, 1]
    log.close()
    log.close()  # idempotent
    assert stats_ms([]) == {"n": 0}
    assert stats_ms([0.001, 0.002])["max_ms"] == pytest.approx(2.0)


def test_every_vehicle_link_fulfils_the_protocol() -> None:
    """Contract: the MAVSDK adapter and the test fake have every VehicleLink method, same shape."""
    import inspect

    from tests.fakes import FakeLink
    from vosc_mission.vehicle.link import VehicleLink
    from vosc_mission.vehicle.mavsdk_link import MavsdkLink

    wanted = {name: member for name, member in inspect.getmembers(VehicleLink, inspect.isfunction)
              if not name.startswith("_")}
    assert {"connect", "wait_ready", "state", "arm", "disarm", "takeoff", "land", "hold",
            "set_velocity_ned", "start_offboard", "stop_offboard", "emergency_brake",
            "emergency_hold", "close"} <= set(wanted)
    for impl in (MavsdkLink, FakeLink):
        for name, proto in wanted.items():
            got = getattr(impl, name, None)
            assert got is not None, (impl.__name__, name)
            assert inspect.iscoroutinefunction(got) == inspect.iscoroutinefunction(proto), (impl, name)
            assert list(inspect.signature(got).parameters) == list(inspect.signature(proto).parameters), (impl, name)


def test_connection_urls_are_checked() -> None:
    from vosc_mission.vehicle.link import ConnectUrlError, check_url

    for ok in ("udpin://0.0.0.0:14540", "udpout://127.0.0.1:5", "serial:///dev/ttyAMA0:921600",
               "tcpout://10.0.0.2:5760", "tcpin://0.0.0.0:5760"):
        assert check_url(ok) == ok
    for bad in ("udp://:14540", "tcp://h:5760", "bogus://x", "serial:///dev/ttyAMA0",
                "udpin://", "14540"):
        with pytest.raises(ConnectUrlError):
            check_url(bad)
    with pytest.raises(ConnectUrlError, match="udpin://.*udpout://"):  # the replacement named
        check_url("udp://:14540")


@pytest.mark.parametrize("url", ["udp://:14540", "tcp://127.0.0.1:5760", "bogus://x"])
def test_check_and_fly_mission_refuse_the_same_urls(
        url: str, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    from vosc_mission.commands.check import check_cmd
    from vosc_mission.commands.fly import fly_cmd

    mission = Path(__file__).resolve().parents[1] / "data" / "fly_e2e.yaml"
    assert check_cmd(url, None, 1.0, False) == 2
    assert fly_cmd(mission, url, None, tmp_path / "log", 50.0, "hold", "vosc", 1.0, None,
                   quiet=True) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(url in line for line in err), err


def test_phase_shift_puts_the_slots_just_after_a_periodic_feed() -> None:
    from vosc_mission.service.timing import phase_shift

    T = 0.020
    rng = np.random.default_rng(3)
    # Two arrival clusters per slot phase (a 20 Hz feed on a 50 Hz grid), +-0.3 ms of noise.
    rel = np.mod(np.concatenate([0.002 + rng.normal(0, 0.0003, 60), 0.008 + rng.normal(0, 0.0003, 60)]), T)
    shift = phase_shift(rel, T)
    wait_before = np.mod(-rel, T)  # time from arrival to the next slot
    wait_after = np.mod(shift - rel, T)
    assert wait_after.max() < wait_before.max() - 0.005
    assert wait_after.max() < T - 0.014 + 0.003  # period minus the 14 ms gap, plus bin and margin
    assert wait_after.min() > 0.0  # every cluster ends before its slot
    # An aperiodic feed (phases everywhere) gives no shift; an aligned grid stays put.
    assert phase_shift(rng.uniform(0, T, 2000), T) == 0.0
    assert phase_shift(np.mod(rel - shift, T), T) == 0.0
