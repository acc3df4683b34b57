"""Obstacle track feed, format v1: the one encoder and the one parser.

A datagram is one UTF-8 JSON object (at most MAX_DATAGRAM bytes):

    {"v": 1, "frame": "local_enu", "stamp": 1765530000.125,
     "tracks": [{"id": "dyn-1", "position": [x, y, z], "velocity": [vx, vy, vz],
                 "radius": 0.4, "covariance": [[...3x3 or 6x6...]], "stamp": 1765530000.1}]}

- `stamp`: sender's UNIX time in seconds (message-level; a track may carry its own).
- `frame`: "local_enu" (the mission frame, metres) or "local_ned" (PX4's local frame).
- `id`: string of 1..64 printable characters, or a non-negative integer (kept as its text).
- `velocity` optional: without it the service's Kalman filter estimates it.
- `covariance` optional: 3x3 position or 6x6 position+velocity, m^2 (and m^2/s^2).
- Keys starting with "x-" (message or track level) are extensions and are ignored; any
  other unknown key refuses the message (it catches misspelt field names).
Spec for users: docs/tracks.md. Every refusal is a TrackError whose `.reason` is a short
code (see REASONS) that the service counts per reason.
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
MAX_ID_LEN = 64  # characters
MAX_INT_ID = 2**53  # largest integer id (exact in a JSON double)
MAX_ABS_COORD = 1.0e5  # m, positions beyond this are out of any local frame
MAX_SPEED = 200.0  # m/s
MAX_RADIUS = 1000.0  # m
MAX_COV = 1.0e8  # m^2, largest covariance entry
FRAMES = ("local_enu", "local_ned")
TRACK_KEYS = frozenset({"id", "stamp", "position", "velocity", "radius", "covariance"})
MESSAGE_KEYS = frozenset({"v", "frame", "stamp", "tracks"})

# Reason codes carried by TrackError.reason.
REASONS = (
    "oversize",  # datagram longer than MAX_DATAGRAM
    "json",  # not UTF-8 JSON, or not a JSON object
    "version",  # missing or unsupported "v"
    "frame",  # missing or unknown frame
    "type",  # a field of the wrong JSON type or shape
    "non_finite",  # NaN or infinity
    "range",  # a value outside its allowed range (coordinates, speed, radius, stamp)
    "too_many",  # more than MAX_TRACKS tracks
    "unknown_key",  # a key that v1 does not define
    "id",  # bad track id
    "covariance",  # covariance not symmetric or not positive semi-definite
)


class TrackError(ValueError):
    """A datagram that is not a valid v1 track message; str() says why, .reason is a code."""

    def __init__(self, message: str, reason: str = "type") -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Track:
    """One obstacle observation, always in ENU after parsing."""

    id: str
    stamp: float  # UNIX s
    position: np.ndarray  # (3,) m ENU
    radius: float  # m
    velocity: np.ndarray | None = None  # (3,) m/s ENU
    covariance: np.ndarray | None = None  # (3, 3) or (6, 6) ENU, m^2 (m^2/s^2)


def encode_message(tracks: Sequence[Track], stamp: float, frame: str = "local_enu") -> bytes:
    """Serialise ENU tracks to one datagram in `frame` (local_enu or local_ned).

    Raises ValueError for an unknown frame or non-finite numbers (JSON has no NaN).
    """
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r}")
    conv = (lambda v: np.asarray(v, float)) if frame == "local_enu" else ned_to_enu
    items = []
    for tr in tracks:
        item: dict = {
            "id": tr.id,
            "stamp": float(tr.stamp),
            "position": [float(x) for x in conv(tr.position)],
            "radius": float(tr.radius),
        }
        if tr.velocity is not None:
            item["velocity"] = [float(x) for x in conv(tr.velocity)]
        if tr.covariance is not None:
            item["covariance"] = _cov_frame(np.asarray(tr.covariance, float), frame).tolist()
        items.append(item)
    msg = {"v": FORMAT_VERSION, "frame": frame, "stamp": float(stamp), "tracks": items}
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


def _cov_frame(cov: np.ndarray, frame: str) -> np.ndarray:
    """A 3x3 or 6x6 covariance between ENU and `frame` (the swap is an involution)."""
    if frame == "local_enu":
        return cov
    if cov.shape == (3, 3):
        return cov_enu_to_ned(cov)
    out = cov.copy()
    for i in (0, 3):
        for j in (0, 3):
            out[i : i + 3, j : j + 3] = cov_enu_to_ned(cov[i : i + 3, j : j + 3])
    return out


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite_floats(value, n: int, what: str, limit: float) -> list[float]:
    """The n numbers of a JSON list as floats, checked (plain Python: a datagram's few
    numbers cost less this way than as numpy arrays)."""
    if not isinstance(value, list) or len(value) != n:
        raise TrackError(f"{what}: expected a list of {n} numbers, got {_short(value)}", "type")
    if not all(_is_number(x) for x in value):
        raise TrackError(f"{what}: non-numeric value in {_short(value)}", "type")
    try:
        out = [float(x) for x in value]
    except OverflowError:  # a huge JSON integer
        raise TrackError(f"{what}: magnitude above {limit:g}", "range") from None
    if not all(map(math.isfinite, out)):
        raise TrackError(f"{what}: non-finite value in {_short(value)}", "non_finite")
    if any(abs(x) > limit for x in out):
        raise TrackError(f"{what}: magnitude above {limit:g} in {_short(value)}", "range")
    return out


def _finite_vec(value, n: int, what: str, limit: float) -> np.ndarray:
    return np.array(_finite_floats(value, n, what, limit))


def _number(value, what: str) -> float:
    if not _is_number(value):
        raise TrackError(f"{what}: expected a number, got {_short(value)}", "type")
    try:
        x = float(value)
    except OverflowError:
        raise TrackError(f"{what}: number too large", "range") from None
    if not math.isfinite(x):
        raise TrackError(f"{what}: non-finite value {_short(value)}", "non_finite")
    return x


def _check_keys(obj: dict, allowed: frozenset, where: str) -> None:
    for key in obj:
        if key not in allowed and not (isinstance(key, str) and key.startswith("x-")):
            raise TrackError(f"{where}: unknown key {_short(key)}", "unknown_key")


def _track_id(value, where: str) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= MAX_INT_ID:
        return str(value)
    if (
        not isinstance(value, str)
        or not 0 < len(value) <= MAX_ID_LEN
        or not value.isprintable()
    ):
        raise TrackError(
            f"{where}.id: expected 1..{MAX_ID_LEN} printable chars or an integer, "
            f"got {_short(value)}",
            "id",
        )
    return value


def _stamp(value, what: str) -> float:
    x = _number(value, what)
    if x <= 0.0:
        raise TrackError(f"{what}: {x:g} is not a UNIX time in seconds", "range")
    return x


class TrackList(list):
    """The tracks of one message (a plain list) plus the message's own `stamp` (UNIX s),
    so that the time of an empty heartbeat can be checked too."""

    stamp: float = math.nan


def decode_message(data: bytes, max_bytes: int = MAX_DATAGRAM) -> TrackList:
    """Parse one datagram into ENU tracks. Raises TrackError on anything malformed.

    The whole message is refused if any track in it is malformed (no partial reads).
    Time plausibility (future or stale stamps) needs a clock and is the caller's job.
    Returns a list of Track with the message stamp as `.stamp`.
    """
    if len(data) > max_bytes:
        raise TrackError(f"datagram of {len(data)} bytes exceeds {max_bytes}", "oversize")
    try:
        msg = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError covers JSONDecodeError and integers beyond the int-parsing limit.
        raise TrackError(f"not UTF-8 JSON: {exc.__class__.__name__}", "json") from None
    if not isinstance(msg, dict):
        raise TrackError("message is not a JSON object", "json")
    version = msg.get("v")
    if not (isinstance(version, int) and not isinstance(version, bool)) or version != FORMAT_VERSION:
        raise TrackError(f"v: unsupported version {_short(version)}", "version")
    frame = msg.get("frame")
    if not isinstance(frame, str) or frame not in FRAMES:
        raise TrackError(f"frame: unknown frame {_short(frame)}", "frame")
    _check_keys(msg, MESSAGE_KEYS, "message")
    stamp = _stamp(msg.get("stamp"), "stamp")
    items = msg.get("tracks")
    if not isinstance(items, list):
        raise TrackError(f"tracks: expected a list, got {_short(items)}", "type")
    if len(items) > MAX_TRACKS:
        raise TrackError(f"tracks: {len(items)} tracks exceeds {MAX_TRACKS}", "too_many")
    to_enu = (lambda v: v) if frame == "local_enu" else ned_to_enu
    out = TrackList()
    out.stamp = stamp
    for k, item in enumerate(items):
        where = f"tracks[{k}]"
        if not isinstance(item, dict):
            raise TrackError(f"{where}: expected an object", "type")
        _check_keys(item, TRACK_KEYS, where)
        tid = _track_id(item.get("id"), where)
        tstamp = _stamp(item["stamp"], f"{where}.stamp") if "stamp" in item else stamp
        pos = to_enu(_finite_vec(item.get("position"), 3, f"{where}.position", MAX_ABS_COORD))
        radius = _number(item.get("radius"), f"{where}.radius")
        if not 0.0 < radius <= MAX_RADIUS:
            raise TrackError(f"{where}.radius: {radius:g} outside (0, {MAX_RADIUS:g}] m", "range")
        vel = None
        if item.get("velocity") is not None:
            vel = to_enu(_finite_vec(item["velocity"], 3, f"{where}.velocity", MAX_SPEED))
        cov = None
        if item.get("covariance") is not None:
            cov = _covariance(item["covariance"], f"{where}.covariance", frame)
            if cov.shape == (6, 6) and vel is None:
                raise TrackError(f"{where}.covariance: 6x6 needs a velocity", "covariance")
        out.append(Track(tid, tstamp, pos, radius, vel, cov))
    return out


def _covariance(value, what: str, frame: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) not in (3, 6):
        raise TrackError(f"{what}: expected a 3x3 or 6x6 matrix", "type")
    n = len(value)
    rows = [_finite_floats(row, n, what, MAX_COV) for row in value]
    scale = max(1.0, max(abs(x) for row in rows for x in row))
    tol = 1e-9 * scale
    off = [(i, j) for i in range(n) for j in range(i + 1, n)]
    if any(abs(rows[i][j] - rows[j][i]) > tol for i, j in off):
        raise TrackError(f"{what}: not symmetric", "covariance")
    cov = np.array(rows)
    if any(rows[i][j] != 0.0 or rows[j][i] != 0.0 for i, j in off):
        cov = 0.5 * (cov + cov.T)
        low = float(np.linalg.eigvalsh(cov).min())
    else:  # diagonal (the usual noise^2 I): its eigenvalues are its diagonal
        low = min(rows[i][i] for i in range(n))
    if low < -tol:
        raise TrackError(f"{what}: not positive semi-definite", "covariance")
    return _cov_frame(cov, frame)
