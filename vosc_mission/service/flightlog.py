"""The flight log: what the service saw and did, written and flushed as it flies.

DIR/trajectory.csv  one row per setpoint: state (ENU, mission time), command, decision
                    (header starts like the simulator's, so `vosc plot DIR` reads it);
                    sent_by: `slot` (the periodic grid) or `track` (answering new tracks)
DIR/obstacles.csv   the obstacles handed to the planner each cycle (t,id,x,y,z,radius,...)
DIR/tracks.csv      every accepted track as received (rate-capped under floods)
DIR/events.jsonl    mode changes, failsafes, drop counters, one JSON object a line
DIR/summary.json    written at the end: outcome, exit code, timing statistics, counters
DIR/flight.mcap     the same (cycles, obstacles, tracks, events, summary) as typed MCAP
                    channels on UNIX time (vosc_mission.mcaplog), for Foxglove
Rows wait in memory and are written every FLUSH_S of the flight (and at the end, also
after Ctrl-C, SIGTERM or an error); events are written at once. A crash (SIGKILL, power
loss) loses at most the last FLUSH_S of rows (of flight.mcap: the open chunk, as before).
A failure of the MCAP copy (a bug, a full disk) never stops the flight: it is closed,
the event `mcap_failed` says why, and the CSV files go on.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from vosc_mission.jsonsafe import json_safe
from vosc_mission.mcaplog import McapLog

TRAJECTORY_HEADER = (
    "t,x,y,z,vx,vy,vz,cmd_vx,cmd_vy,cmd_vz,mode,threats,replanned,sensed,plan_ms,"
    "yaw_deg,planner_vx,planner_vy,planner_vz,tracks,pos_age_ms,late_ms,"
    "track_latency_ms,sent_unix,flight_mode,sent_by"
)
OBSTACLES_HEADER = "t,id,x,y,z,radius,vx,vy,vz,sigma"
TRACKS_HEADER = "t,arrival_unix,stamp,id,x,y,z,radius,vx,vy,vz,has_cov"
TRACK_ROWS_PER_S = 2000  # cap of tracks.csv rows per second
FLUSH_S = 0.5  # s between two writes of the rows (a crash loses at most this much)
LOG_FILES = ("trajectory.csv", "obstacles.csv", "tracks.csv", "events.jsonl", "summary.json",
             "flight.mcap")


def existing_flight_log(directory: Path, ignore: tuple[str, ...] = ()) -> str | None:
    """The name of a flight-log file already in `directory`, or None (so none is
    overwritten). `ignore`: names the caller writes itself and may replace (`vosc simulate`
    passes its own outputs: a flight log is still found by the files only a flight writes)."""
    for name in LOG_FILES:
        if name not in ignore and (Path(directory) / name).exists():
            return name
    return None


def _f(x: float, nd: int = 4) -> str:
    return f"{x:.{nd}f}" if math.isfinite(x) else ""


def _csv_id(text: str) -> str:
    return '"' + text.replace('"', '""') + '"' if any(ch in text for ch in ',"\n\r') else text


class FlightLog:
    """Line-oriented writers for one flight. Thread-safe event(); rows from the loop only."""

    def __init__(self, directory: Path) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        found = existing_flight_log(self.dir)
        if found is not None:
            raise FileExistsError(errno.EEXIST, "already holds a flight log", str(self.dir / found))
        # Mode "x": an existing flight log is never overwritten (FileExistsError instead).
        self._events = (self.dir / "events.jsonl").open("x", buffering=1 << 16)
        self._traj = (self.dir / "trajectory.csv").open("x", buffering=1 << 16)
        self._obs = (self.dir / "obstacles.csv").open("x", buffering=1 << 16)
        self._tracks = (self.dir / "tracks.csv").open("x", buffering=1 << 16)
        self._traj.write(TRAJECTORY_HEADER + "\n")
        self._obs.write(OBSTACLES_HEADER + "\n")
        self._tracks.write(TRACKS_HEADER + "\n")
        # rows waiting for the next flush, per file (one write a flush)
        self._rows: dict[Any, list[str]] = {self._traj: [], self._obs: [], self._tracks: []}
        self._next_flush = -math.inf  # time.monotonic() of the next bounded flush
        self._lock = threading.Lock()
        self._track_window = (0, 0)  # (second, rows in it)
        self.tracks_suppressed = 0
        self._mcap: McapLog | None = McapLog(self.dir / "flight.mcap", "xb", clock="unix",
                                             batch=True)
        self.mcap_error: str | None = None
        self._last_unix = time.time()  # send time of the last cycle: the obstacles' time
        self._summary: dict | None = None
        self.flush()

    def _to_mcap(self, method: str, *args: Any) -> None:
        """Hand a record to the MCAP copy; on any failure close it and say so, once."""
        m = self._mcap
        if m is None:
            return
        try:
            getattr(m, method)(*args)
        except Exception as exc:  # noqa: BLE001 - the MCAP copy must never stop a flight
            self._mcap = None
            self.mcap_error = f"{type(exc).__name__}: {exc}"
            with contextlib.suppress(Exception):
                m.close()
            self.event("mcap_failed", None, error=self.mcap_error)

    def mcap(self, topic: str, time_s: float, message: dict[str, Any]) -> None:
        """One message of a flight.mcap-only channel (the scene: vosc_mission.viz)."""
        self._to_mcap("write", topic, time_s, message)

    def event(self, name: str, mission_t: float | None = None, **fields: Any) -> None:
        rec = {"unix": round(time.time(), 6), "t": None if mission_t is None else round(mission_t, 4),
               "event": name}
        rec.update(fields)
        line = json.dumps(json_safe(rec), default=_json_default, allow_nan=False) + "\n"
        with self._lock:
            if not self._events.closed:
                self._events.write(line)
                self._events.flush()
        self._to_mcap("event", rec["unix"], rec["t"], name, json_safe(fields))

    def cycle(self, t: float, pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray, mode: str,
              threats: int, replanned: bool, sensed: int, plan_ms: float, yaw_deg: float,
              planner_v: np.ndarray, tracks: int, pos_age_ms: float, late_ms: float,
              latency_ms: float, sent_unix: float, flight_mode: str,
              by_track: bool = False) -> None:
        row = ",".join((
            _f(t), _f(pos[0]), _f(pos[1]), _f(pos[2]), _f(vel[0]), _f(vel[1]), _f(vel[2]),
            _f(cmd[0]), _f(cmd[1]), _f(cmd[2]), mode, str(threats), str(int(replanned)),
            str(sensed), _f(plan_ms, 3), _f(yaw_deg, 2), _f(planner_v[0]), _f(planner_v[1]),
            _f(planner_v[2]), str(tracks), _f(pos_age_ms, 2), _f(late_ms, 3), _f(latency_ms, 3),
            _f(sent_unix, 6), flight_mode, "track" if by_track else "slot",
        ))
        self._rows[self._traj].append(row + "\n")
        self._last_unix = sent_unix
        self._to_mcap("cycle", sent_unix, t, pos, vel, cmd, mode, threats, replanned, sensed,
                      plan_ms, yaw_deg, planner_v, tracks, pos_age_ms, late_ms, latency_ms,
                      flight_mode)

    def obstacles(self, t: float, ids, pos: np.ndarray, radius: np.ndarray, vel: np.ndarray,
                  cov: np.ndarray | None) -> None:
        if len(ids) == 0:
            return
        sigma = (np.sqrt(np.maximum(np.trace(cov, axis1=1, axis2=2), 0.0) / 3.0)
                 if cov is not None else np.zeros(len(ids)))
        ts = _f(t)
        lines = [
            f"{ts},{_csv_id(i)},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{r:.4f},{v[0]:.4f},{v[1]:.4f},{v[2]:.4f},{s:.4f}\n"
            for i, p, r, v, s in zip(ids, pos, radius, vel, sigma, strict=True)
        ]
        self._rows[self._obs].append("".join(lines))
        self._to_mcap("obstacles", self._last_unix, t, ids, pos, radius, vel, sigma)

    def track(self, t: float, arrival: float, tr: Any) -> None:
        sec = int(arrival)
        window, rows = self._track_window
        if sec != window:
            window, rows = sec, 0
        if rows >= TRACK_ROWS_PER_S:
            self.tracks_suppressed += 1
            self._track_window = (window, rows)
            return
        self._track_window = (window, rows + 1)
        p = tr.position
        v = tr.velocity if tr.velocity is not None else (math.nan,) * 3
        self._rows[self._tracks].append(
            f"{_f(t)},{arrival:.6f},{tr.stamp:.6f},{_csv_id(tr.id)},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},"
            f"{tr.radius:.4f},{_f(v[0])},{_f(v[1])},{_f(v[2])},{int(tr.covariance is not None)}\n"
        )
        if self._mcap is not None:
            self._to_mcap("track", arrival, t if 0 <= t else None, tr.stamp, tr.id, p,
                          tr.velocity, tr.radius, tr.covariance)

    def flush(self) -> None:
        """Write every waiting row now (and the MCAP copy's batch)."""
        for fh, rows in self._rows.items():
            if not fh.closed:
                if rows:
                    fh.write("".join(rows))
                    rows.clear()
                fh.flush()
        self._to_mcap("flush")
        self._next_flush = time.monotonic() + FLUSH_S

    def maybe_flush(self, now: float | None = None) -> bool:
        """flush() when FLUSH_S have passed since the last one (now: time.monotonic() s).
        Called once a cycle; True when it wrote."""
        if (time.monotonic() if now is None else now) < self._next_flush:
            return False
        self.flush()
        return True

    def summary(self, data: dict) -> None:
        path = self.dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(json_safe(data), indent=2, default=_json_default, allow_nan=False) + "\n")
        tmp.replace(path)
        self._summary = json_safe(data)

    def close(self) -> None:
        self.flush()
        self._to_mcap("close", self._summary)
        with self._lock:
            for fh in (self._traj, self._obs, self._tracks, self._events):
                if not fh.closed:
                    fh.close()


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return str(obj)


def stats_ms(values_s: list[float] | np.ndarray) -> dict[str, float | int]:
    """n, mean, p50, p99, max of durations given in seconds, reported in ms."""
    arr = np.asarray(values_s, dtype=float) * 1e3
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        return {"n": 0}
    return {
        "n": int(arr.size),
        "mean_ms": round(float(arr.mean()), 3),
        "p50_ms": round(float(np.percentile(arr, 50)), 3),
        "p99_ms": round(float(np.percentile(arr, 99)), 3),
        "max_ms": round(float(arr.max()), 3),
    }
