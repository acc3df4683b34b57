"""Ground-truth CSV logs of the mock (same trajectory/obstacles format as `vosc simulate`).

Rows are stamped with the monotonic time; the mission clock (t = 0 at the first OFFBOARD
entry) is known only later, so rows before it wait in a bounded buffer and are written with
negative t when the clock starts. Files are flushed on every write tick.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import numpy as np

TRAJECTORY_HEADER = "t,x,y,z,vx,vy,vz"
OBSTACLES_HEADER = "t,id,x,y,z,radius"
SETPOINTS_HEADER = "recv_time,t,frame,type_mask,x,y,z,vx,vy,vz,yaw,kernel_time"
EVENTS_HEADER = "recv_time,t,event,detail"
PENDING_MAX = 200_000  # entries per file kept before the mission clock starts (oldest dropped)
STILL_PERIOD = 1.0  # s between obstacle snapshots before the clock starts (they are still)


def _f(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4f}"


def _csv_id(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""').replace("\n", " ").replace("\r", " ") + '"'
    return text


class GroundTruthLog:
    """DIR/trajectory.csv, obstacles.csv (ENU), setpoints.csv (NED, as received), events.csv."""

    def __init__(self, directory: Path) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.dir = directory
        self._files = {}
        for name, header in (("trajectory", TRAJECTORY_HEADER), ("obstacles", OBSTACLES_HEADER),
                             ("setpoints", SETPOINTS_HEADER), ("events", EVENTS_HEADER)):
            fh = open(directory / f"{name}.csv", "w", encoding="utf-8", newline="")  # noqa: SIM115
            fh.write(header + "\n")
            fh.flush()
            self._files[name] = fh
        self._pending: dict[str, deque] = {k: deque(maxlen=PENDING_MAX) for k in self._files}
        self.t0: float | None = None  # monotonic time of mission t = 0
        self._last_still = -float("inf")
        self.dirty = False

    # Each row is (monotonic stamp, formatter(t) -> line).
    def _row(self, name: str, mono: float, fmt) -> None:
        if self.t0 is None:
            self._pending[name].append((mono, fmt))
        else:
            self._files[name].write(fmt(mono - self.t0))
            self.dirty = True

    def trajectory(self, mono: float, p: np.ndarray, v: np.ndarray) -> None:
        vals = ",".join(_f(float(x)) for x in (*p, *v))
        self._row("trajectory", mono, lambda t: f"{t:.4f},{vals}\n")

    def obstacles(self, mono: float, ids, position: np.ndarray, radius: np.ndarray) -> None:
        rows = [
            f"{_csv_id(i)},{_f(p[0])},{_f(p[1])},{_f(p[2])},{_f(r)}\n"
            for i, p, r in zip(ids, position.tolist(), radius.tolist(), strict=True)
        ]
        if not rows:
            return
        if self.t0 is None:  # still world: one snapshot per STILL_PERIOD is enough
            if mono - self._last_still < STILL_PERIOD:
                return
            self._last_still = mono
        self._row("obstacles", mono, lambda t: "".join(f"{t:.4f},{r}" for r in rows))

    def setpoint(self, unix: float, mono: float, frame: int, type_mask: int,
                 pos: np.ndarray, vel: np.ndarray, yaw: float | None,
                 kernel_unix: float | None = None) -> None:
        """One setpoint: handled at UNIX `unix`, received by the kernel at `kernel_unix`."""
        vals = ",".join(_f(float(x)) for x in (*pos, *vel, math.nan if yaw is None else yaw))
        k = unix if kernel_unix is None else kernel_unix
        self._row("setpoints", mono,
                  lambda t: f"{unix:.6f},{t:.4f},{frame},{type_mask},{vals},{k:.6f}\n")

    def event(self, unix: float, mono: float, event: str, detail: str = "") -> None:
        detail = detail.replace('"', "'")
        self._row("events", mono, lambda t: f'{unix:.6f},{t:.4f},{event},"{detail}"\n')

    def start_clock(self, t0: float) -> None:
        """Mission time 0 is monotonic time t0: write the waiting rows with negative t."""
        if self.t0 is not None:
            return
        self.t0 = t0
        for name, rows in self._pending.items():
            for mono, fmt in rows:
                self._files[name].write(fmt(mono - t0))
            rows.clear()
        self.flush()

    def flush(self) -> None:
        for fh in self._files.values():
            fh.flush()
        self.dirty = False

    def close(self, now: float) -> None:
        """Flush and close; without a mission clock, rows are written with t <= 0 up to now."""
        if self.t0 is None:
            self.start_clock(now)
        self.flush()
        for fh in self._files.values():
            fh.close()
