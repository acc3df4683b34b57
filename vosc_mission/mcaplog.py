"""MCAP flight logs (DIR/flight.mcap): typed JSON channels that Foxglove and the `mcap`
tools read, beside the CSV files (which stay the reference: `vosc plot` reads those).

Channels (message encoding `json`, each with a JSON schema; units m, m/s, ms, frame local
ENU; `t` is mission time s, null before the mission starts):

  /vehicle/state     vosc.VehicleState  t, position, velocity          one per cycle/step
  /command           vosc.Command       t, velocity (sent), planner_velocity, yaw_deg
  /planner/decision  vosc.Decision      t, mode, threats, replanned, sensed, plan_ms
  /obstacles         vosc.Obstacles     t, obstacles[{id, position, velocity, radius,
                                        sigma}]: those handed to the planner that cycle
                                        (simulator: every obstacle's true state)
  /tracks            vosc.Track         every track as received and logged (service only)
  /events            vosc.Event         t, event, fields (events.jsonl; simulator: start,
                                        mode changes, end)
  /scene             foxglove.SceneUpdate  the 3D scene at 10 Hz (a flight with no live
                                        view: 2 Hz, viz.recorder.RECORD_HZ): vehicle,
                                        obstacles at their radius and inflated radius,
                                        collision cones
  /scene/global      foxglove.SceneUpdate  the global B-spline, when it is new
  /scene/local       foxglove.SceneUpdate  the local trajectory, when it changes
  /planner/cones     vosc.Cones         with each /scene: t, speed_mps, command_mps,
                                        clearance_m, nearest_id, cones[{id, apex, axis,
                                        half_angle_deg, distance, radius, length, ttc, by}]
                                        (vosc_mission.viz.recorder)

One clock per file: log and publish times are UNIX time for `vosc fly-mission` (the
setpoint's send time, a track's arrival, an event's time), mission time from 0 for
`vosc simulate` (so the same run writes the same file). The summary (summary.json) is a
metadata record `summary` with key `json`. Chunks are LZ4-compressed, CHUNK_BYTES each: a
crash loses at most the open chunk (`mcap recover` reads the rest). With `batch` (the
service's flight log) messages wait in memory until `flush()` (FlightLog calls it every
FLUSH_S) and go into the chunk together; they would be lost with the open chunk anyway.
While a live view serves (vosc_mission.viz.live), every message is written at once and
also goes to it.

The service's per-cycle rows (`cycle`, `obstacles`, `track`) are encoded by format
strings, byte for byte what `encode` makes of the same dicts
(tests/unit/test_flightlog_batch.py), at a third of json.dumps' cost.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from vosc_mission.jsonsafe import json_safe
from vosc_mission.viz import live as _live
from vosc_mission.viz.scene_msgs import SCENE_UPDATE_SCHEMA

CHUNK_BYTES = 256 << 10  # compressing one chunk takes ~0.3 ms (measured: docs/service.md)
PROFILE = "vosc"

_VEC = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_T = {"type": ["number", "null"], "description": "mission time, s"}
_NUM = {"type": ["number", "null"]}


def _schema(title: str, properties: dict[str, Any]) -> bytes:
    return json.dumps({"title": title, "type": "object", "properties": properties}).encode()


_OBSTACLE = {"type": "object", "properties": {
    "id": {"type": "string"}, "position": _VEC, "velocity": _VEC,
    "radius": {"type": "number", "description": "m"},
    "sigma": {"type": "number", "description": "position std dev, m (0: exact)"}}}
CHANNELS: dict[str, tuple[str, bytes]] = {
    "/vehicle/state": ("vosc.VehicleState", _schema("vehicle state (ENU)", {
        "t": _T, "position": _VEC, "velocity": _VEC, "pos_age_ms": _NUM,
        "flight_mode": {"type": "string"}})),
    "/command": ("vosc.Command", _schema("velocity command (ENU)", {
        "t": _T, "velocity": _VEC, "planner_velocity": _VEC, "yaw_deg": _NUM,
        "late_ms": _NUM, "track_latency_ms": _NUM})),
    "/planner/decision": ("vosc.Decision", _schema("planner decision", {
        "t": _T, "mode": {"type": "string"}, "threats": {"type": "integer"},
        "replanned": {"type": "boolean"}, "sensed": {"type": "integer"}, "plan_ms": _NUM,
        "tracks": {"type": "integer"}})),
    "/obstacles": ("vosc.Obstacles", _schema("obstacles given to the planner (ENU)", {
        "t": _T, "obstacles": {"type": "array", "items": _OBSTACLE}})),
    "/tracks": ("vosc.Track", _schema("obstacle track as received (ENU)", {
        "t": _T, "arrival_unix": {"type": "number"}, "stamp": {"type": "number"},
        "id": {"type": "string"}, "position": _VEC,
        "velocity": {"type": ["array", "null"], "items": {"type": "number"}},
        "radius": {"type": "number"},
        "covariance": {"type": ["array", "null"], "items": {"type": "array"}}})),
    "/events": ("vosc.Event", _schema("event", {
        "t": _T, "event": {"type": "string"}, "fields": {"type": "object"}})),
    "/scene": ("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    "/scene/global": ("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    "/scene/local": ("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    "/planner/cones": ("vosc.Cones", _schema("collision cones of the threatening obstacles", {
        "t": _T, "speed_mps": _NUM, "command_mps": _NUM,
        "clearance_m": {"type": ["number", "null"],
                        "description": "nearest obstacle: centre distance - radius - body, m"},
        "nearest_id": {"type": ["string", "null"]}, "cones": {"type": "array", "items": {"type": "object", "properties": {
            "id": {"type": "string"}, "apex": _VEC, "axis": _VEC,
            "half_angle_deg": {"type": "number"},
            "distance": {"type": "number", "description": "apex to obstacle centre, m"},
            "radius": {"type": "number", "description": "inflated radius R~, m"},
            "length": {"type": "number", "description": "apex to the tangent circle, m"},
            "ttc": {"type": "number", "description": "time to collision, s"},
            "by": {"type": "string", "enum": ["flown", "command", "both"]}}}}})),
}


def to_ns(seconds: float) -> int:
    """Seconds -> integer nanoseconds (MCAP's time); negative or non-finite -> 0."""
    return int(round(seconds * 1e9)) if math.isfinite(seconds) and seconds > 0 else 0


class McapLog:
    """One flight.mcap. write() is thread-safe; close() writes the summary and the index.
    With `live` (default), messages also go to the process's live view while one serves;
    with `batch`, they wait for flush() (or close()) unless a live view serves."""

    def __init__(self, path: Path, mode: str = "xb", clock: str = "unix",
                 metadata: dict[str, str] | None = None, live: bool = True,
                 batch: bool = False) -> None:
        self.path = Path(path)
        self._fh: BinaryIO = self.path.open(mode)
        self._w = Writer(self._fh, chunk_size=CHUNK_BYTES, compression=CompressionType.LZ4)
        self._w.start(profile=PROFILE, library="vosc-mission")
        self._lock = threading.Lock()
        self._ids: dict[str, int] = {}
        for topic, (name, schema) in CHANNELS.items():
            sid = self._w.register_schema(name=name, encoding="jsonschema", data=schema)
            self._ids[topic] = self._w.register_channel(topic, "json", sid)
        self._w.add_metadata("clock", {"log_time": clock, **(metadata or {})})
        self._seq = 0
        self.closed = False
        self._tee = _live.publisher() if live else None
        self._pending: list[tuple[int, int, bytes, int]] | None = (
            [] if batch and self._tee is None else None)

    def write(self, topic: str, time_s: float, message: dict[str, Any]) -> None:
        """One message on `topic` at `time_s` (the file's clock, s)."""
        self._put(topic, to_ns(time_s), encode(message))

    def _put(self, topic: str, ns: int, data: bytes) -> None:
        """One encoded message at ns (the file's clock, ns): into the chunk, or the batch."""
        with self._lock:
            if self.closed:
                return
            self._seq += 1
            if self._pending is not None:
                self._pending.append((self._ids[topic], ns, data, self._seq))
            else:
                self._w.add_message(self._ids[topic], log_time=ns, data=data, publish_time=ns,
                                    sequence=self._seq)
        if self._tee is not None:
            self._tee(topic, ns, data)

    def flush(self) -> None:
        """Put the batched messages into the file's chunks (a full chunk is written out)."""
        with self._lock:
            self._drain()

    def _drain(self) -> None:
        pending = self._pending
        if not pending or self.closed:
            return
        add = self._w.add_message
        try:
            for cid, ns, data, seq in pending:
                add(cid, log_time=ns, data=data, publish_time=ns, sequence=seq)
        finally:
            pending.clear()

    def close(self, summary: dict[str, Any] | None = None) -> None:
        with self._lock:
            if self.closed:
                return
            try:
                self._drain()
            finally:
                self.closed = True
            if summary is not None:
                text = json.dumps(summary, allow_nan=False, default=_default)
                self._w.add_metadata("summary", {"json": text})
            self._w.finish()
            self._fh.close()

    # ------------------------------------------------ the service's rows (FlightLog)

    def cycle(self, unix: float, t: float, pos: Any, vel: Any, cmd: Any, mode: str,
              threats: int, replanned: bool, sensed: int, plan_ms: float, yaw_deg: float,
              planner_v: Any, tracks: int, pos_age_ms: float, late_ms: float,
              latency_ms: float, flight_mode: str) -> None:
        """One setpoint: /vehicle/state, /command and /planner/decision at `unix` (s)."""
        tt = _j(t)
        ns = to_ns(unix)
        self._put("/vehicle/state", ns, (
            f'{{"t": {tt}, "position": {_jv(pos)}, "velocity": {_jv(vel)}, '
            f'"pos_age_ms": {_j(pos_age_ms)}, "flight_mode": {_js(flight_mode)}}}').encode())
        self._put("/command", ns, (
            f'{{"t": {tt}, "velocity": {_jv(cmd)}, "planner_velocity": {_jv(planner_v)}, '
            f'"yaw_deg": {_j(yaw_deg)}, "late_ms": {_j(late_ms)}, '
            f'"track_latency_ms": {_j(latency_ms)}}}').encode())
        self._put("/planner/decision", ns, (
            f'{{"t": {tt}, "mode": {_js(mode)}, "threats": {int(threats)}, '
            f'"replanned": {"true" if replanned else "false"}, "sensed": {int(sensed)}, '
            f'"plan_ms": {_j(plan_ms)}, "tracks": {int(tracks)}}}').encode())

    def obstacles(self, time_s: float, t: float, ids: Any, pos: np.ndarray, radius: np.ndarray,
                  vel: np.ndarray, sigma: np.ndarray) -> None:
        """The obstacles handed to the planner at `time_s` (s): one /obstacles message."""
        rows = zip(ids, np.asarray(pos, float).tolist(), np.asarray(vel, float).tolist(),
                   np.asarray(radius, float).tolist(), np.asarray(sigma, float).tolist(),
                   strict=True)
        items = ", ".join(
            f'{{"id": {_js(str(i))}, "position": {_jv(p)}, "velocity": {_jv(v)}, '
            f'"radius": {_j(r)}, "sigma": {_j(s)}}}' for i, p, v, r, s in rows)
        self._put("/obstacles", to_ns(time_s),
                  f'{{"t": {_j(t)}, "obstacles": [{items}]}}'.encode())

    def track(self, arrival: float, t: float | None, stamp: float, track_id: str,
              position: Any, velocity: Any, radius: float, covariance: Any) -> None:
        """One track as received, at its arrival (UNIX s); t: mission time s or None."""
        vel = "null" if velocity is None else _jv(velocity)
        if covariance is None:
            cov = "null"
        else:
            cov = "[" + ", ".join(
                "[" + ", ".join(map(_j, row)) + "]"
                for row in np.asarray(covariance, float).tolist()) + "]"
        self._put("/tracks", to_ns(arrival), (
            f'{{"t": {"null" if t is None else _j(t)}, "arrival_unix": {_j(arrival)}, '
            f'"stamp": {_j(stamp)}, "id": {_js(track_id)}, "position": {_jv(position)}, '
            f'"velocity": {vel}, "radius": {_j(radius)}, "covariance": {cov}}}').encode())

    def event(self, time_s: float, t: float | None, name: str, fields: dict[str, Any]) -> None:
        self.write("/events", time_s, {"t": t, "event": name, "fields": fields})


def _j(x: Any) -> str:
    """A number as json.dumps writes it (float repr), null when not finite."""
    x = float(x)
    return repr(x) if math.isfinite(x) else "null"


def _jv(a: Any) -> str:
    """A 3-vector as json.dumps writes a list of its numbers (null where not finite)."""
    return f"[{_j(a[0])}, {_j(a[1])}, {_j(a[2])}]"


_STR_CACHE: dict[str, str] = {}


def _js(text: str) -> str:
    """A string as json.dumps writes it (the few modes and ids of a flight, cached)."""
    out = _STR_CACHE.get(text)
    if out is None:
        if len(_STR_CACHE) >= 4096:
            _STR_CACHE.clear()
        out = _STR_CACHE[text] = json.dumps(text)
    return out


def encode(message: dict[str, Any]) -> bytes:
    """A message as the JSON the channels carry (NaN and infinities as null)."""
    try:
        return json.dumps(message, allow_nan=False, default=_default).encode()
    except ValueError:  # a NaN or infinity somewhere: null, as in the CSV's empty cells
        return json.dumps(json_safe(message), allow_nan=False, default=_default).encode()


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return _clean(obj.item())
    return str(obj)


def _clean(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, list):
        return [_clean(x) for x in obj]
    return obj


# ------------------------------------------------ the simulator's run (written at the end)


def write_simulation(path: Path, t: np.ndarray, position: np.ndarray, velocity: np.ndarray,
                     command: np.ndarray, modes: list[str], threats: np.ndarray,
                     replanned: np.ndarray, sensed: np.ndarray, plan_s: np.ndarray,
                     ids: tuple[str, ...], obs_position: np.ndarray, obs_velocity: np.ndarray,
                     radius: np.ndarray, summary: dict[str, Any],
                     scene: Sequence[tuple[str, float, dict[str, Any]]] = ()) -> None:
    """flight.mcap of one simulated run (clock: mission time), overwriting an earlier one.
    `scene`: (topic, mission time s, message) of the scene channels, in time order, put
    in among the steps' messages (a live view, if any, had them as they were made)."""
    log = McapLog(path, mode="wb", clock="mission_time", live=False)
    try:
        ts, pos, vel, cmd = t.tolist(), position.tolist(), velocity.tolist(), command.tolist()
        ms = (plan_s * 1e3).tolist()
        n = len(ids)
        zero = [0.0] * n
        rad = np.asarray(radius, float).tolist()
        log.event(0.0, 0.0, "start", {"mission": summary.get("mission"),
                                      "planner": summary.get("planner"),
                                      "seed": summary.get("seed"), "obstacles": n})
        last_mode = None
        j = 0
        for k, tk in enumerate(ts):
            while j < len(scene) and scene[j][1] <= tk:
                log.write(*scene[j])
                j += 1
            log.write("/vehicle/state", tk, {"t": tk, "position": pos[k], "velocity": vel[k]})
            log.write("/command", tk, {"t": tk, "velocity": cmd[k]})
            log.write("/planner/decision", tk, {
                "t": tk, "mode": modes[k], "threats": int(threats[k]),
                "replanned": bool(replanned[k]), "sensed": int(sensed[k]), "plan_ms": ms[k]})
            if n:
                log.write("/obstacles", tk, {"t": tk, "obstacles": [
                    {"id": i, "position": p, "velocity": v, "radius": r, "sigma": s}
                    for i, p, v, r, s in zip(ids, obs_position[k].tolist(),
                                             obs_velocity[k].tolist(), rad, zero, strict=True)]})
            if modes[k] != last_mode:
                log.event(tk, tk, "mode", {"mode": modes[k], "previous": last_mode})
                last_mode = modes[k]
        for rec in scene[j:]:
            log.write(*rec)
        end = ts[-1] if ts else 0.0
        log.event(end, end, "end", {"reason": summary.get("end_reason"),
                                    "success": summary.get("success")})
    finally:
        log.close(summary)
