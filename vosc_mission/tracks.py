"""Obstacle track feed, format v1: the one encoder and the one parser.

A datagram is one UTF-8 JSON object (at most MAX_DATAGRAM bytes):

    {"v": 1, "frame": "local_enu", "stamp": 1765530000.125,
     "tracks": [{"id": "dyn-1", "position": [x, y, z], "velocity": [vx, vy, vz],
                 "radius": 0.4, "covariance": [[...3x3 or 6x6...]], "stamp": 1765530000.1}]}

- `stamp`: sender's UNIX time in seconds (message-level; a track may carry its own).
- `frame`: "local_enu" (the mission frame, metres) or "local_ned" (PX4's local frame).
- `velocity` optional: without it the service's Kalman filter estimates it.
- `covariance` optional: 3x3 position or 6x6 position+velocity, m^2 (and m^2/s^2).
Spec for users: docs/tracks.md.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vosc_mission.core.frames import cov_enu_to_ned, ned_to_enu

FORMAT_VERSION = 1
MAX_DATAGRAM = 65_000  # bytes
MAX_TRACKS = 256  # per message
MAX_ID_LEN = 64
MAX_ABS_COORD = 1.0e5  # m
MAX_SPEED = 200.0  # m/s
FRAMES = ("local_enu", "local_ned")


class TrackError(ValueError):
    """A datagram that is not a valid v1 track message; the text says why."""


@dataclass(frozen=True)
class Track:
    """One obstacle observation, always in ENU after parsing."""

    id: str
    stamp: float  # UNIX s
    position: np.ndarray  # (3,) m ENU
    radius: float  # m
    velocity: np.ndarray | None = None  # (3,) m/s ENU
    covariance: np.ndarray | None = None  # (3, 3) or (6, 6) ENU


def encode_message(tracks: Sequence[Track], stamp: float, frame: str = "local_enu") -> bytes:
    """Serialise ENU tracks to one datagram in `frame` (local_enu or local_ned)."""
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r}")
    conv = (lambda v: v) if frame == "local_enu" else ned_to_enu  # the swap is an involution
    items = []
    for tr in tracks:
        item: dict = {
            "id": tr.id,
            "stamp": tr.stamp,
            "position": [float(x) for x in conv(tr.position)],
            "radius": float(tr.radius),
        }
        if tr.velocity is not None:
            item["velocity"] = [float(x) for x in conv(tr.velocity)]
        if tr.covariance is not None:
            item["covariance"] = _cov_frame(np.asarray(tr.covariance, float), frame).tolist()
        items.append(item)
    msg = {"v": FORMAT_VERSION, "frame": frame, "stamp": float(stamp), "tracks": items}
    return json.dumps(msg, separators=(",", ":")).encode()


def _cov_frame(cov: np.ndarray, frame: str) -> np.ndarray:
    if frame == "local_enu":
        return cov
    if cov.shape == (3, 3):
        return cov_enu_to_ned(cov)
    out = cov.copy()
    for i in (0, 3):
        for j in (0, 3):
            out[i : i + 3, j : j + 3] = cov_enu_to_ned(cov[i : i + 3, j : j + 3])
    return out


def _finite_vec(value, n: int, what: str, limit: float) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise TrackError(f"{what}: expected a list of {n} numbers, got {_short(value)}")
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise TrackError(f"{what}: non-numeric value in {_short(value)}")
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise TrackError(f"{what}: non-finite value in {_short(value)}")
    if np.any(np.abs(arr) > limit):
        raise TrackError(f"{what}: magnitude above {limit:g} in {_short(value)}")
    return arr


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _number(value, what: str) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise TrackError(f"{what}: expected a number, got {_short(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise TrackError(f"{what}: non-finite value {_short(value)}")
    return x


def decode_message(data: bytes) -> list[Track]:
    """Parse one datagram into ENU tracks. Raises TrackError on anything malformed.

    The whole message is refused if any track in it is malformed (no partial reads).
    """
    if len(data) > MAX_DATAGRAM:
        raise TrackError(f"datagram of {len(data)} bytes exceeds {MAX_DATAGRAM}")
    try:
        msg = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise TrackError(f"not UTF-8 JSON: {exc.__class__.__name__}") from None
    if not isinstance(msg, dict):
        raise TrackError("message is not a JSON object")
    if msg.get("v") != FORMAT_VERSION:
        raise TrackError(f"v: unsupported version {_short(msg.get('v'))}")
    frame = msg.get("frame")
    if frame not in FRAMES:
        raise TrackError(f"frame: unknown frame {_short(frame)}")
    stamp = _number(msg.get("stamp"), "stamp")
    items = msg.get("tracks")
    if not isinstance(items, list):
        raise TrackError("tracks: expected a list")
    if len(items) > MAX_TRACKS:
        raise TrackError(f"tracks: {len(items)} tracks exceeds {MAX_TRACKS}")
    to_enu = (lambda v: v) if frame == "local_enu" else ned_to_enu
    out: list[Track] = []
    for k, item in enumerate(items):
        where = f"tracks[{k}]"
        if not isinstance(item, dict):
            raise TrackError(f"{where}: expected an object")
        unknown = set(item) - {"id", "stamp", "position", "velocity", "radius", "covariance"}
        if unknown:
            raise TrackError(f"{where}: unknown key {sorted(unknown)[0]!r}")
        tid = item.get("id")
        if not isinstance(tid, str) or not tid or len(tid) > MAX_ID_LEN:
            raise TrackError(f"{where}.id: expected a string of 1..{MAX_ID_LEN} chars")
        tstamp = _number(item["stamp"], f"{where}.stamp") if "stamp" in item else stamp
        pos = to_enu(_finite_vec(item.get("position"), 3, f"{where}.position", MAX_ABS_COORD))
        radius = _number(item.get("radius"), f"{where}.radius")
        if not 0.0 < radius <= 1000.0:
            raise TrackError(f"{where}.radius: {radius:g} outside (0, 1000] m")
        vel = None
        if item.get("velocity") is not None:
            vel = to_enu(_finite_vec(item["velocity"], 3, f"{where}.velocity", MAX_SPEED))
        cov = None
        if item.get("covariance") is not None:
            cov = _covariance(item["covariance"], f"{where}.covariance", frame)
        out.append(Track(tid, tstamp, pos, radius, vel, cov))
    return out


def _covariance(value, what: str, frame: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) not in (3, 6):
        raise TrackError(f"{what}: expected a 3x3 or 6x6 matrix")
    n = len(value)
    rows = [_finite_vec(row, n, what, 1.0e8) for row in value]
    cov = np.vstack(rows)
    if not np.allclose(cov, cov.T, atol=1e-9 * max(1.0, float(np.abs(cov).max()))):
        raise TrackError(f"{what}: not symmetric")
    if np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < -1e-9:
        raise TrackError(f"{what}: not positive semi-definite")
    return _cov_frame(cov, frame)  # the ENU<->NED swap is an involution
