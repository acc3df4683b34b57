"""Fault injection between the service and PX4 SITL, and PX4's side of the story.

- `Relay`: a UDP relay on PX4's API port (PX4 instance N sends to 127.0.0.1:14540+N); the
  service connects to the relay's own port (`relay.url`). The test cuts the link
  (`cut(seconds)`) and reads what PX4 said on it: flight modes over time (HEARTBEAT),
  STATUSTEXT, PX4's local position (LOCAL_POSITION_NED, ENU rows) and COMMAND_ACKs. It
  keeps listening after the service died, so PX4's failsafe is seen too. It never binds
  the shared GCS port 14550.
- `TrackSender`: a perception stack stand-in playing the mission's obstacles on --tracks.
- `start_service` / `wait_event`: `vosc fly-mission` as a child process and its events.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from tests.px4.sitl import API_BASE_PORT  # noqa: E402
from vosc_mission.mission import Mission  # noqa: E402
from vosc_mission.tracks import Track, encode_message  # noqa: E402

PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND"}
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
RELAY_SYSID = 250  # our own MAVLink system id for injected commands


def px4_mode(custom_mode: int) -> str:
    """PX4 custom_mode -> a mode name (MAVSDK's spelling for the common ones)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return PX4_AUTO_SUB.get(sub, f"AUTO_{sub}")
    return PX4_MAIN.get(main, f"MODE_{main}")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Px4View:
    """What PX4 said on the API link, unix-stamped."""

    modes: list[tuple[float, str, bool]] = field(default_factory=list)  # changes: unix, mode, armed
    texts: list[tuple[float, str]] = field(default_factory=list)  # STATUSTEXT
    acks: list[tuple[float, int, int]] = field(default_factory=list)  # unix, command, result
    position: list[tuple[float, ...]] = field(default_factory=list)  # unix, ENU x y z vx vy vz


class Relay:
    """Forwards UDP both ways between PX4 instance `instance` and the service; cuttable."""

    def __init__(self, instance: int) -> None:
        self.sysid = instance + 1
        self._px4_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._px4_sock.bind(("127.0.0.1", API_BASE_PORT + instance))
        self._svc_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._svc_sock.bind(("127.0.0.1", 0))
        self.service_port = free_udp_port()
        self.url = f"udpin://127.0.0.1:{self.service_port}"
        self._px4_addr: tuple[str, int] | None = None
        self._cut_until = 0.0
        self.cuts: list[tuple[float, float]] = []  # unix start, end
        self.dropped = 0
        self.view = Px4View()
        self._lock = threading.Lock()
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._out = mavlink.MAVLink(None, srcSystem=RELAY_SYSID, srcComponent=190)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()

    def cut(self, seconds: float) -> None:
        """Drop every datagram, both ways, for `seconds` from now."""
        now = time.time()
        with self._lock:
            self._cut_until = now + seconds
            self.cuts.append((now, now + seconds))

    def _cut(self, now: float) -> bool:
        with self._lock:
            return now < self._cut_until

    def _run(self) -> None:
        socks = [self._px4_sock, self._svc_sock]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.1)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:  # ICMP port unreachable while the service is not up
                    continue
                now = time.time()
                if s is self._px4_sock:
                    self._px4_addr = addr
                    if not self._cut(now):
                        self._send(self._svc_sock, data, ("127.0.0.1", self.service_port))
                    else:
                        self.dropped += 1
                    self._observe(now, data)  # PX4's side is seen even while cut
                elif self._px4_addr is not None:
                    if not self._cut(now):
                        self._send(self._px4_sock, data, self._px4_addr)
                    else:
                        self.dropped += 1

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    def _observe(self, now: float, data: bytes) -> None:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # a torn or unknown message: not ours to judge
            return
        v = self.view
        for m in msgs:
            if m.get_srcSystem() != self.sysid:
                continue
            kind = m.get_type()
            if kind == "LOCAL_POSITION_NED":
                v.position.append((now, m.y, m.x, -m.z, m.vy, m.vx, -m.vz))
            elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                mode, armed = px4_mode(m.custom_mode), bool(m.base_mode & 128)
                if not v.modes or v.modes[-1][1:] != (mode, armed):
                    v.modes.append((now, mode, armed))
            elif kind == "STATUSTEXT":
                v.texts.append((now, m.text))
            elif kind == "COMMAND_ACK":
                v.acks.append((now, m.command, m.result))

    def command_long(self, command: int, *params: float) -> None:
        """Send COMMAND_LONG to PX4 from our own system id (bypasses any cut)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        msg = self._out.command_long_encode(self.sysid, 1, command, 0, *p)
        if self._px4_addr is not None:
            self._send(self._px4_sock, msg.pack(self._out), self._px4_addr)

    def param_set(self, name: str, value: float, int32: bool = True) -> None:
        """PARAM_SET (PX4 int32 values go bytewise into the float field)."""
        import struct

        raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int32 else float(value)
        kind = mavlink.MAV_PARAM_TYPE_INT32 if int32 else mavlink.MAV_PARAM_TYPE_REAL32
        msg = self._out.param_set_encode(self.sysid, 1, name.encode(), raw, kind)
        if self._px4_addr is not None:
            self._send(self._px4_sock, msg.pack(self._out), self._px4_addr)

    def positions(self) -> np.ndarray:
        """(N, 7): unix, ENU x y z, vx vy vz from PX4's LOCAL_POSITION_NED."""
        return np.array(self.view.position, dtype=float).reshape(-1, 7)

    def mode_at(self, unix: float) -> str | None:
        last = None
        for t, mode, _ in self.view.modes:
            if t > unix:
                break
            last = mode
        return last

    def modes_after(self, unix: float) -> list[tuple[float, str]]:
        """Mode changes from `unix` on as (s after unix, mode), the mode at `unix` first."""
        out = [(0.0, self.mode_at(unix) or "?")]
        out += [(round(t - unix, 2), m) for t, m, _ in self.view.modes if t > unix]
        return out

    def texts_after(self, unix: float) -> list[tuple[float, str]]:
        return [(round(t - unix, 2), s) for t, s in self.view.texts if t > unix]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._px4_sock.close()
        self._svc_sock.close()


class TrackSender:
    """Sends the mission's obstacles as tracks at `rate_hz`, on a clock started by `start()`."""

    def __init__(self, mission: Mission, port: int, rate_hz: float = 20.0) -> None:
        self.world = mission.world()
        self.addr = ("127.0.0.1", port)
        self.rate_hz = rate_hz
        self._t0: float | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tracks", daemon=True)
        self.stopped_at: float | None = None
        self._thread.start()

    def start(self, t0_unix: float) -> None:
        """Mission time 0 = `t0_unix`; before it, empty heartbeats are sent."""
        self._t0 = t0_unix

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.time()
            tracks = []
            if self._t0 is not None:
                s = self.world.at(now - self._t0)
                tracks = [Track(str(i), now, p, float(r), v)
                          for i, p, r, v in zip(self.world.ids, s.position, self.world.radius,
                                                s.velocity, strict=True)]
            try:
                self._sock.sendto(encode_message(tracks, now), self.addr)
            except OSError:
                pass
            time.sleep(1.0 / self.rate_hz)

    def stop(self) -> None:
        """The perception stack dies: nothing more is sent."""
        self.stopped_at = time.time()
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


def start_service(mission: Path, url: str, log: Path, *extra: str,
                  tracks_port: int | None = None, virtual: bool = True) -> subprocess.Popen:
    """`vosc fly-mission` as a child process (stdout/stderr into log's parent)."""
    cmd = [sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(mission), "--connect", url,
           "--tracks", f"udp://127.0.0.1:{tracks_port or free_udp_port()}", "--log", str(log),
           "--ready-timeout", "60", "--quiet", *extra]
    if virtual:
        cmd.append("--virtual-obstacles")
    log.parent.mkdir(parents=True, exist_ok=True)
    out = (log.parent / f"{log.name}.out").open("w")
    return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True)


def events(log: Path) -> list[dict]:
    """Every parsed line of events.jsonl (a torn last line raises: it must not happen)."""
    path = log / "events.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line]


def wait_event(log: Path, name: str, timeout: float, proc: subprocess.Popen | None = None) -> dict:
    """The first `name` event in the log; AssertionError after `timeout` s or if proc ended."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            for ev in events(log):
                if ev["event"] == name:
                    return ev
        except json.JSONDecodeError:
            pass  # a line being written
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.02)
    tail = (log.parent / f"{log.name}.out").read_text()[-1500:] if (
        log.parent / f"{log.name}.out").exists() else ""
    raise AssertionError(f"no {name!r} event within {timeout:g} s; service said: {tail}")


def clearance(rows: np.ndarray, t0_unix: float, mission: Mission) -> tuple[float, str, float]:
    """Min clearance (m) of positions rows (unix, ENU xyz...) to the mission's obstacles
    on the mission clock t0_unix: (clearance, obstacle id, mission time s)."""
    world = mission.world()
    if not len(rows) or not len(world):
        return math.inf, "", math.nan
    body = mission.vehicle.body_radius
    best = (math.inf, "", math.nan)
    for r in rows:
        t = r[0] - t0_unix
        c = np.linalg.norm(world.at(t).position - r[1:4], axis=1) - world.radius - body
        i = int(np.argmin(c))
        if c[i] < best[0]:
            best = (float(c[i]), str(world.ids[i]), round(float(t), 2))
    return best
