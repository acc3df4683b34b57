"""The flight log's cheaper writing: the MCAP rows by format strings are byte for byte what
json.dumps makes of the same messages, and the rows reach the disk every FLUSH_S and at the
end, never lost on a clean close."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.mcapcheck import read_mcap
from vosc_mission import mcaplog
from vosc_mission.mcaplog import encode
from vosc_mission.service import flightlog
from vosc_mission.service.flightlog import FlightLog


def _n(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _v(a):
    return [_n(a[0]), _n(a[1]), _n(a[2])]


class _Capture(mcaplog.McapLog):
    """A McapLog that keeps what it would write (no file)."""

    def __init__(self) -> None:  # no file, no writer
        self.got: list[tuple[str, int, bytes]] = []

    def _put(self, topic: str, ns: int, data: bytes) -> None:
        self.got.append((topic, ns, data))


_num = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                 st.sampled_from([0.0, -0.0, 1e-300, 123456789.123456, 1.765e9 + 0.125]))
_vec = st.lists(_num, min_size=3, max_size=3).map(np.array)
_text = st.one_of(st.sampled_from(["track", "avoid", "OFFBOARD", "brake_stale"]),
                  st.text(min_size=1, max_size=12))


@settings(max_examples=300, deadline=None)
@given(st.floats(1.0, 2e9), _num, _vec, _vec, _vec, _text, st.integers(0, 300), st.booleans(),
       st.integers(0, 300), _num, _num, _vec, st.integers(0, 300), _num, _num, _num, _text)
def test_cycle_messages_are_what_json_dumps_writes(unix, t, pos, vel, cmd, mode, threats,
                                                   replanned, sensed, plan_ms, yaw, pv, tracks,
                                                   age, late, lat, fmode) -> None:
    cap = _Capture()
    cap.cycle(unix, t, pos, vel, cmd, mode, threats, replanned, sensed, plan_ms, yaw, pv,
              tracks, age, late, lat, fmode)
    tt = _n(t)
    want = [
        ("/vehicle/state", {"t": tt, "position": _v(pos), "velocity": _v(vel),
                            "pos_age_ms": _n(age), "flight_mode": fmode}),
        ("/command", {"t": tt, "velocity": _v(cmd), "planner_velocity": _v(pv),
                      "yaw_deg": _n(yaw), "late_ms": _n(late), "track_latency_ms": _n(lat)}),
        ("/planner/decision", {"t": tt, "mode": mode, "threats": int(threats),
                               "replanned": bool(replanned), "sensed": int(sensed),
                               "plan_ms": _n(plan_ms), "tracks": int(tracks)}),
    ]
    assert [(topic, data) for topic, _, data in cap.got] == [(k, encode(m)) for k, m in want]
    assert {ns for _, ns, _ in cap.got} == {mcaplog.to_ns(unix)}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(_text, _vec, _vec, _num, _num), max_size=5), _num)
def test_obstacles_message_is_what_json_dumps_writes(rows, t) -> None:
    cap = _Capture()
    n = len(rows)
    ids = [r[0] for r in rows]
    pos = np.array([r[1] for r in rows], float).reshape(n, 3)
    vel = np.array([r[2] for r in rows], float).reshape(n, 3)
    rad = np.array([r[3] for r in rows], float)
    sig = np.array([r[4] for r in rows], float)
    cap.obstacles(5.0, t, ids, pos, rad, vel, sig)
    want = {"t": _n(t), "obstacles": [
        {"id": str(i), "position": p, "velocity": v, "radius": r, "sigma": s}
        for i, p, v, r, s in zip(ids, pos.tolist(), vel.tolist(), rad.tolist(), sig.tolist(),
                                 strict=True)]}
    assert cap.got[0][2] == encode(want)


@settings(max_examples=200, deadline=None)
@given(_num, _text, _vec, st.none() | _vec, st.floats(0.01, 100.0),
       st.none() | st.sampled_from([3, 6]), st.floats(-1.0, 1e3))
def test_track_message_is_what_json_dumps_writes(stamp, tid, pos, vel, radius, ncov, t) -> None:
    cov = None if ncov is None else np.arange(ncov * ncov, dtype=float).reshape(ncov, ncov) / 7
    cap = _Capture()
    tr = SimpleNamespace(id=tid, stamp=float(stamp) if math.isfinite(float(stamp)) else 1.0,
                         position=pos, velocity=vel, radius=radius, covariance=cov)
    cap.track(1.7e9, t if t >= 0 else None, tr.stamp, tr.id, tr.position, tr.velocity,
              tr.radius, tr.covariance)
    want = {"t": _n(t) if t >= 0 else None, "arrival_unix": 1.7e9, "stamp": tr.stamp,
            "id": tid, "position": [float(c) for c in pos],
            "velocity": None if vel is None else [float(c) for c in vel],
            "radius": float(radius), "covariance": None if cov is None else cov.tolist()}
    assert cap.got[0][2] == encode(want)


def _cycle(log: FlightLog, k: int) -> None:
    z = np.zeros(3)
    log.cycle(0.02 * k, z, z, z, "track", 0, False, 0, 0.1, 90.0, z, 0, 1.0, 0.0, math.nan,
              1.7e9 + 0.02 * k, "OFFBOARD")
    log.track(0.02 * k, 1.7e9 + 0.02 * k, SimpleNamespace(
        id="a", stamp=1.7e9 + 0.02 * k, position=z, velocity=None, radius=0.5, covariance=None))


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_rows_reach_the_disk_every_flush_interval_and_at_close(tmp_path: Path) -> None:
    log = FlightLog(tmp_path)  # flushed once at creation: the headers are on disk
    t0 = log._next_flush
    for k in range(10):
        _cycle(log, k)
        assert not log.maybe_flush(t0 - flightlog.FLUSH_S + 0.01 * k)  # within the interval
    assert _lines(tmp_path / "trajectory.csv") == 1 and _lines(tmp_path / "tracks.csv") == 1
    assert log.maybe_flush(t0)  # FLUSH_S after the last flush: everything written
    assert _lines(tmp_path / "trajectory.csv") == 11 and _lines(tmp_path / "tracks.csv") == 11
    for k in range(10, 25):
        _cycle(log, k)
    log.event("end_of_mission", 0.5)  # events are written at once
    assert json.loads((tmp_path / "events.jsonl").read_text().splitlines()[-1])["event"] == "end_of_mission"
    log.close()  # the normal end (also after Ctrl-C or SIGTERM): nothing waiting is lost
    assert _lines(tmp_path / "trajectory.csv") == 26 and _lines(tmp_path / "tracks.csv") == 26
    m = read_mcap(tmp_path / "flight.mcap")
    assert len(m["messages"]["/vehicle/state"]) == 25 and len(m["messages"]["/tracks"]) == 25
    assert m["log_times"]["/vehicle/state"] == sorted(m["log_times"]["/vehicle/state"])
