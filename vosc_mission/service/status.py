"""What `vosc fly-mission` shows while it flies: a snapshot of the service and its text.

The service builds a `FlightStatus` from fields it already keeps (`FlightService.status()`,
cheap, no I/O); the command layer polls it at ~4 Hz and hands it to a `StatusPrinter`,
which owns the terminal: on a terminal one line rewritten in place (carriage return, no
curses), otherwise a plain line at each phase change and every `every` seconds.
`format_status` is pure: a snapshot (and one taken earlier, for the rates) -> one line.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import TextIO

import numpy as np

# The phases of a flight, in order (FlightService._phase); "landing": the on-exit landing,
# from PX4's acknowledgement of the land command until the vehicle is on the ground.
PHASES = ("init", "connect", "ready", "arm", "takeoff", "offboard_start", "mission", "finish",
          "landing")
RATE_WINDOW_S = 1.0  # s, the rates are averaged over about this long


@dataclass(frozen=True)
class FlightStatus:
    """One read-only snapshot of a flight. None where not known (yet)."""

    at: float  # monotonic s when it was taken
    phase: str
    mission_t: float | None = None  # s since offboard start
    goal_m: float | None = None  # distance to the goal, m
    altitude: float | None = None  # ENU z above the local origin, m
    speed: float | None = None  # vehicle speed, m/s
    mode: str | None = None  # planner mode of the last setpoint sent
    nearest_id: str | None = None  # the nearest obstacle the planner saw last
    nearest_clearance: float | None = None  # its clearance, m (below 0: contact)
    setpoints: int = 0  # setpoints sent in the mission so far
    tracks: int = 0  # valid tracks received so far

    @staticmethod
    def of(at: float, phase: str, mission_t: float | None, position: np.ndarray,
           velocity: np.ndarray, goal: np.ndarray, mode: str | None = None,
           obstacles=None, body_radius: float = 0.0, setpoints: int = 0,
           tracks: int = 0) -> FlightStatus:
        """A snapshot from the vehicle's ENU position and velocity (NaN = unknown) and the
        obstacles (core.types.Obstacles) the planner saw, if any."""
        pos = np.asarray(position, float)
        known = bool(np.all(np.isfinite(pos)))
        speed = float(np.linalg.norm(velocity))
        nearest_id, clearance = None, None
        if known and obstacles is not None and len(obstacles):
            c = (np.linalg.norm(obstacles.position - pos, axis=1) - obstacles.radius
                 - body_radius)
            k = int(np.argmin(c))
            nearest_id, clearance = str(obstacles.ids[k]), float(c[k])
        return FlightStatus(
            at=at, phase=phase, mission_t=mission_t,
            goal_m=float(np.linalg.norm(np.asarray(goal, float) - pos)) if known else None,
            altitude=float(pos[2]) if known else None,
            speed=speed if math.isfinite(speed) else None, mode=mode,
            nearest_id=nearest_id, nearest_clearance=clearance,
            setpoints=int(setpoints), tracks=int(tracks))


def ctrl_c_notice(on_exit: str) -> str:
    """What Ctrl-C does during the mission, following --on-exit (one line)."""
    return f"Ctrl-C: stop offboard, then {on_exit} (again: stop waiting)"


def _rate(now: FlightStatus, before: FlightStatus | None, field: str) -> float | None:
    if before is None or now.at - before.at <= 0.0:
        return None
    return (getattr(now, field) - getattr(before, field)) / (now.at - before.at)


def format_status(s: FlightStatus, before: FlightStatus | None = None) -> str:
    """One line: phase, mission time, distance to goal (while landing: the altitude
    instead), speed, planner mode, nearest obstacle and its clearance, setpoint rate and
    tracks per second (the rates from `before`, an earlier snapshot of the same flight).
    Unknown fields are left out."""
    parts = [s.phase]
    if s.mission_t is not None:
        parts.append(f"t {s.mission_t:5.1f} s")
    if s.phase == "landing":
        if s.altitude is not None:
            parts.append(f"alt {s.altitude:5.1f} m")
    elif s.goal_m is not None:
        parts.append(f"goal {s.goal_m:5.1f} m")
    if s.speed is not None:
        parts.append(f"{s.speed:4.1f} m/s")
    if s.mode is not None:
        parts.append(f"mode {s.mode}")
    if s.nearest_id is not None and s.nearest_clearance is not None:
        parts.append(f"nearest {s.nearest_id} {s.nearest_clearance:.2f} m")
    elif s.phase == "mission":
        parts.append("no obstacle in range")
    sp = _rate(s, before, "setpoints")
    if sp is not None and s.phase == before.phase == "mission":
        parts.append(f"setpoints {sp:4.1f} Hz")
    tr = _rate(s, before, "tracks")
    if tr is not None:
        parts.append(f"tracks {tr:4.1f}/s")
    return " | ".join(parts)


class StatusPrinter:
    """Renders snapshots to `stream` (the command layer's stderr); thread-safe.

    tty: one line rewritten in place (cut to `width` columns so it never wraps); the
    Ctrl-C notice on its own line when the mission starts. Not a tty: a plain line with
    `prefix` at each phase change and every `every` s. Other output to the same stream
    goes through `write_above` (or `clear()` first), so it never lands inside the line."""

    def __init__(self, stream: TextIO, tty: bool, on_exit: str = "land", every: float = 5.0,
                 prefix: str = "vosc fly-mission: ", width: int = 120) -> None:
        self.stream = stream
        self.tty = tty
        self.on_exit = on_exit
        self.every = every
        self.prefix = prefix
        self.width = max(int(width), 20)
        self._lock = threading.Lock()
        self._history: deque[FlightStatus] = deque()
        self._phase: str | None = None
        self._last_plain = -math.inf
        self._shown = ""  # the text on the live line now ("" = none)

    def _before(self, s: FlightStatus) -> FlightStatus | None:
        """The oldest snapshot within RATE_WINDOW_S (after adding s), for the rates."""
        self._history.append(s)
        while len(self._history) > 2 and s.at - self._history[1].at >= RATE_WINDOW_S:
            self._history.popleft()
        before = self._history[0]
        return before if before is not s else None

    def update(self, s: FlightStatus) -> None:
        with self._lock:
            line = format_status(s, self._before(s))
            changed = s.phase != self._phase
            self._phase = s.phase
            out = []
            if self.tty:
                if changed and s.phase == "mission":
                    out.append("\r\x1b[K" + self.prefix + ctrl_c_notice(self.on_exit) + "\n")
                text = (self.prefix + line)[: self.width - 1]
                out.append("\r" + text + "\x1b[K")
                self._shown = text
            else:
                if changed and s.phase == "mission":
                    out.append(self.prefix + ctrl_c_notice(self.on_exit) + "\n")
                if changed or s.at - self._last_plain >= self.every:
                    self._last_plain = s.at
                    out.append(self.prefix + line + "\n")
            if out:
                self._write("".join(out))

    def clear(self) -> None:
        """Take the live line off the terminal (the next update draws it again)."""
        with self._lock:
            if self._shown:
                self._write("\r\x1b[K")
                self._shown = ""

    def write_above(self, text: str) -> None:
        """Write text (whole lines) to the stream without mixing it into the live line."""
        with self._lock:
            pending = self._shown
            if pending:
                self._write("\r\x1b[K")
            self._write(text)
            if pending:
                self._write("\r" + pending + "\x1b[K")

    def close(self) -> None:
        """Leave the last live line on the terminal and end it."""
        with self._lock:
            if self._shown:
                self._write("\n")
                self._shown = ""

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # a closed or broken stderr must not end a flight
            pass


class AboveStatus:
    """A file-like stream for logging.StreamHandler: writes go above the live line."""

    def __init__(self, printer: StatusPrinter) -> None:
        self.printer = printer

    def write(self, text: str) -> int:
        self.printer.write_above(text)
        return len(text)

    def flush(self) -> None:
        pass
