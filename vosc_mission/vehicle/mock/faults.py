"""Fault state of the mock, switched by start flags and control-port `fault` requests.

Times are monotonic seconds passed in by the caller (pure: no clock here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FREEZE_MODES = ("stop", "stale")
_PROB_KEYS = ("ack_drop", "tracks_drop", "tracks_corrupt")
_BOOL_KEYS = ("refuse_arm", "refuse_offboard")
KEYS = ("link_drop", "freeze_telemetry", "freeze_mode", "ack_delay", "wind",
        *_PROB_KEYS, *_BOOL_KEYS)


def _num(value, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{key}: non-finite value {value!r}")
    return x


def validate_request(req: dict) -> dict:
    """Check a fault request; returns it normalised. Raises ValueError naming the key."""
    out: dict = {}
    for key, value in req.items():
        if key not in KEYS:
            raise ValueError(f"unknown fault {key!r} (known: {', '.join(KEYS)})")
        if key in _BOOL_KEYS:
            if not isinstance(value, bool):
                raise ValueError(f"{key}: expected true/false, got {value!r}")
            out[key] = value
        elif key in _PROB_KEYS:
            p = float(value) if isinstance(value, bool) else _num(value, key)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{key}: probability {p:g} outside [0, 1]")
            out[key] = p
        elif key == "freeze_telemetry":
            if isinstance(value, bool):
                out[key] = math.inf if value else 0.0
            else:
                s = _num(value, key)
                if not 0.0 <= s <= 3600.0:
                    raise ValueError(f"{key}: {s:g} outside [0, 3600] s")
                out[key] = s
        elif key == "freeze_mode":
            if value not in FREEZE_MODES:
                raise ValueError(f"{key}: expected one of {FREEZE_MODES}, got {value!r}")
            out[key] = value
        elif key in ("link_drop", "ack_delay"):
            s = _num(value, key)
            if not 0.0 <= s <= 3600.0:
                raise ValueError(f"{key}: {s:g} outside [0, 3600] s")
            out[key] = s
        elif key == "wind":
            if not isinstance(value, list) or len(value) != 3:
                raise ValueError(f"wind: expected [east, north, up] m/s^2, got {value!r}")
            w = [_num(v, key) for v in value]
            if max(abs(v) for v in w) > 50.0:
                raise ValueError(f"wind: component above 50 m/s^2 in {value!r}")
            out[key] = w
    return out


@dataclass
class Faults:
    """What is currently broken. Windows are monotonic end times (s)."""

    link_down_until: float = -math.inf
    telemetry_frozen_until: float = -math.inf
    freeze_mode: str = "stop"
    ack_delay: float = 0.0  # s
    ack_drop: float = 0.0  # probability
    tracks_drop: float = 0.0
    tracks_corrupt: float = 0.0
    refuse_arm: bool = False
    refuse_offboard: bool = False
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s^2 ENU

    def link_down(self, now: float) -> bool:
        return now < self.link_down_until

    def telemetry_frozen(self, now: float) -> bool:
        return now < self.telemetry_frozen_until

    def apply(self, req: dict, now: float) -> dict:
        """Apply a validated (or raw: it is validated) request at monotonic time `now`."""
        req = validate_request(req)
        for key, value in req.items():
            if key == "link_drop":
                self.link_down_until = now + value if value > 0 else -math.inf
            elif key == "freeze_telemetry":
                self.telemetry_frozen_until = now + value if value > 0 else -math.inf
            elif key == "wind":
                self.wind = tuple(value)  # type: ignore[assignment]
            else:
                setattr(self, key, value)
        return req

    def clear(self) -> None:
        self.__init__()  # type: ignore[misc]

    def to_dict(self, now: float) -> dict:
        """JSON view: remaining seconds of the windows (0 when inactive, null = until cleared)."""

        def left(until: float):
            rem = until - now
            return None if math.isinf(until) and until > 0 else max(rem, 0.0)

        return {
            "link_drop": left(self.link_down_until),
            "freeze_telemetry": left(self.telemetry_frozen_until),
            "freeze_mode": self.freeze_mode,
            "ack_delay": self.ack_delay,
            "ack_drop": self.ack_drop,
            "tracks_drop": self.tracks_drop,
            "tracks_corrupt": self.tracks_corrupt,
            "refuse_arm": self.refuse_arm,
            "refuse_offboard": self.refuse_offboard,
            "wind": list(self.wind),
        }
