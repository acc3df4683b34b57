"""The mock vehicle's event loop: MAVLink 2 over UDP, physics, telemetry, tracks, control.

One thread, one `select` loop: received datagrams are handled at once, the plant steps at
a fixed rate in real time (catching up if the loop was late), telemetry streams at their
message intervals, and every state change (armed, mode, landed state) sends an extra
HEARTBEAT at once. This module is the only MAVLink-speaking code of the project.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import os
import select
import socket
import struct
import sys
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from vosc_mission.core.frames import enu_to_ned, ned_to_enu
from vosc_mission.core.world import World
from vosc_mission.vehicle.mock import flight, px4
from vosc_mission.vehicle.mock.config import MockConfig
from vosc_mission.vehicle.mock.faults import Faults
from vosc_mission.vehicle.mock.groundtruth import GroundTruthLog
from vosc_mission.vehicle.mock.perception import Perception

log = logging.getLogger("vosc.mock")

SYSID, COMPID = 1, 1
EARTH_RADIUS = 6_371_000.0  # m
FIRMWARE_VERSION = (1 << 24) | (15 << 16) | (4 << 8) | 0xFF  # "v1.15.4 release", as PX4 packs it
MAX_PEERS = 8
MAX_DATAGRAMS_PER_TICK = 256
CONTROL_MAX = 65_507  # bytes
# Kernel receive stamps (Linux): SO_TIMESTAMPNS puts a struct timespec (CLOCK_REALTIME) in
# the ancillary data of every datagram, so a stamp does not include the mock's own delay.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_TIMESPEC = struct.Struct("@ll")

# Streamed messages and their default intervals (s); SET_MESSAGE_INTERVAL changes them.
M = mavlink
DEFAULT_INTERVALS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.02,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.02,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.02,
    M.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
}
POSITION_MESSAGES = {
    M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_GPS_RAW_INT,
}
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


def _finite(x: float, default: float = math.nan) -> float:
    return float(x) if math.isfinite(x) else default


def _int_param(x: float) -> int | None:
    return int(round(x)) if math.isfinite(x) and abs(x) < 2**31 else None


def _reset_parser(parser: mavlink.MAVLink) -> None:
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _udp(addr: tuple[str, int]) -> socket.socket:
    family = socket.AF_INET6 if ":" in addr[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    sock.bind(addr)
    sock.setblocking(False)
    return sock


def enable_kernel_stamps(sock: socket.socket) -> int:
    """Ask for kernel receive stamps on `sock`; the ancillary buffer size to pass to
    recvmsg (0: not available on this OS, stamps fall back to time.time())."""
    if SO_TIMESTAMPNS is None:
        return 0
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return 0
    return socket.CMSG_SPACE(_TIMESPEC.size)


def kernel_stamp(ancdata: list) -> float | None:
    """The SO_TIMESTAMPNS receive time (UNIX s) in recvmsg ancillary data, or None."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9
    return None


class MockVehicle:
    """A PX4-like vehicle on a UDP socket. `open()`, then `run()` until `request_stop()`.

    Usable in a thread (`run` blocks; `request_stop` is thread-safe) or as the process
    `python -m vosc_mission.vehicle.mock`.
    """

    def __init__(self, config: MockConfig) -> None:
        self.cfg = config
        self.boot = time.monotonic()
        self._stop = False
        self.mission = None
        world = World.free((), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        start_enu = np.zeros(3)
        max_accel = config.max_accel
        sensing, noise, track_rate = math.inf, 0.0, 20.0
        if config.mission is not None:
            from vosc_mission.mission import load_mission

            self.mission = load_mission(config.mission)  # MissionError -> caller (exit 2)
            world = self.mission.world(config.seed)
            route0 = np.asarray(self.mission.route, float)[0]
            start_enu = np.array([route0[0], route0[1], 0.0])
            max_accel = max_accel or self.mission.vehicle.max_accel
            sensing = self.mission.vehicle.sensing_range
            noise = self.mission.perception.position_noise
            track_rate = self.mission.perception.rate
        noise = config.track_noise if config.track_noise is not None else noise
        self.track_period = 1.0 / (config.track_rate or track_rate)
        px4_plant = config.plant == "px4"
        if px4_plant:  # PX4's defaults, as PX4 answers them; only an explicit option changes one
            max_accel = config.max_accel
        overrides = {"MPC_ACC_HOR": max_accel} if max_accel else {}
        if self.mission is not None and not px4_plant:
            # A vehicle tuned for the mission: PX4's speed limits no tighter than the
            # mission's (within the parameters' ranges), so the same flight as in the
            # simulator; --param still overrides.
            v = self.mission.vehicle.max_speed
            overrides.update(MPC_XY_VEL_MAX=min(max(12.0, v), 20.0),
                             MPC_Z_VEL_MAX_UP=min(max(3.0, v), 8.0),
                             MPC_Z_VEL_MAX_DN=min(max(1.5, v), 4.0))
        overrides.update(config.params)
        self.params = px4.Params(overrides)
        self.world = world
        self.rng = np.random.default_rng(config.seed)
        self.perception = Perception(world, sensing, noise, config.track_frame,
                                     config.track_velocity, np.random.default_rng(config.seed))
        self.model = flight.FlightModel(
            position=enu_to_ned(start_enu), params=self.params, lag=config.lag,
            healthy_at=self.boot + config.health_delay,
        )
        if px4_plant:
            from vosc_mission.vehicle.mock.response import TAKEOFF_DELAY, Px4Response

            self.model.plant = Px4Response()
            self.model.takeoff_delay = TAKEOFF_DELAY
        elif config.plant == "quad":
            from vosc_mission.vehicle.mock.quad import RotorpyPlant

            self.model.plant = RotorpyPlant(lag=config.lag)
        self.faults = Faults(
            ack_delay=config.ack_delay, ack_drop=config.ack_drop,
            tracks_drop=config.tracks_drop, tracks_corrupt=config.tracks_corrupt,
            refuse_arm=config.refuse_arm, refuse_offboard=config.refuse_offboard,
            wind=tuple(config.wind),
        )
        self._sync_faults()
        self.scheduled = list(config.scheduled)
        self.lat0, self.lon0, self.alt0 = config.home
        self.home_amsl = self.alt0 - float(self.model.home[2])
        self.mav = mavlink.MAVLink(None, SYSID, COMPID)
        self.mav.robust_parsing = True
        self.parsers: dict[tuple, mavlink.MAVLink] = {}
        self.peers: OrderedDict[tuple, float] = OrderedDict()
        self.targets = list(config.connect_to)
        self.intervals = dict(DEFAULT_INTERVALS)
        self.next_due = {mid: self.boot for mid in self.intervals}
        self.pending_acks: list[tuple[float, mavlink.MAVLink_message]] = []
        self.sock: socket.socket | None = None
        self._anc_size = 0  # recvmsg ancillary buffer for kernel stamps (0 = none)
        self.control: socket.socket | None = None
        self.track_sock: socket.socket | None = None
        self.gt: GroundTruthLog | None = None
        self.counters = {"setpoints": 0, "commands": 0, "tracks_sent": 0, "bad_datagrams": 0,
                         "late_steps": 0, "tracks_dropped": 0, "tracks_corrupted": 0,
                         "acks_dropped": 0}
        self._last_state: tuple | None = None
        self._frozen: dict | None = None
        self._link_was_down = False
        self._parent = os.getppid()

    # ------------------------------------------------------------------ set-up
    def open(self) -> tuple[int, int]:
        """Bind the sockets; returns (mavlink_port, control_port). OSError if a bind fails."""
        self.sock = _udp(self.cfg.bind)
        self._anc_size = enable_kernel_stamps(self.sock)
        self.control = _udp(self.cfg.control_bind)
        if self.cfg.tracks_to:
            v6 = any(":" in host for host, _ in self.cfg.tracks_to)
            self.track_sock = socket.socket(socket.AF_INET6 if v6 else socket.AF_INET,
                                            socket.SOCK_DGRAM)
            self.track_sock.setblocking(False)
            hosts = [host for host, _ in self.cfg.tracks_to]
            if all(map(_is_loopback, hosts)) and (not v6 or all(":" in h for h in hosts)):
                # else the first sendto binds it to every interface (a receive queue
                # reachable from the network, though never read)
                self.track_sock.bind(("::1" if v6 else "127.0.0.1", 0))
        if self.cfg.log_dir is not None:
            self.gt = GroundTruthLog(Path(self.cfg.log_dir))
            self.gt.event(time.time(), time.monotonic(), "start",
                          f"mission={self.cfg.mission} seed={self.cfg.seed}")
        return self.mavlink_port, self.control_port

    @property
    def mavlink_port(self) -> int:
        return self.sock.getsockname()[1] if self.sock else 0

    @property
    def control_port(self) -> int:
        return self.control.getsockname()[1] if self.control else 0

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        now = time.monotonic()
        if self.gt is not None:
            self.gt.event(time.time(), now, "stop", "")
            self.gt.close(now)
            self.gt = None
        for s in (self.sock, self.control, self.track_sock):
            if s is not None:
                s.close()

    # --------------------------------------------------------------- the loop
    def run(self) -> None:
        """Serve until request_stop() (or the parent dies with exit_with_parent)."""
        assert self.sock is not None and self.control is not None, "call open() first"
        dt = 1.0 / self.cfg.rate
        now = time.monotonic()
        next_step, next_track = now + dt, now
        next_log, log_period = now, 1.0 / self.cfg.log_rate
        next_hb, next_parent = now, now + 1.0
        self._check_state(now, force=False)
        while not self._stop:
            now = time.monotonic()
            wake = min(next_step, next_hb, min(self.next_due.values(), default=now + 1),
                       next_track if self.track_sock else math.inf,
                       next_log if self.gt else math.inf,
                       self.pending_acks[0][0] if self.pending_acks else math.inf)
            timeout = min(max(wake - now, 0.0), 0.05)
            try:
                ready, _, _ = select.select([self.sock, self.control], [], [], timeout)
            except InterruptedError:  # pragma: no cover - signal during select
                continue
            now = time.monotonic()
            if self.sock in ready:
                self._drain_mavlink(now)
            if self.control in ready:
                self._drain_control(now)
            # Physics at a fixed step, in real time.
            steps = 0
            while next_step <= now:
                self._physics(next_step, dt)
                next_step += dt
                steps += 1
                if steps > 50:  # the loop stalled: drop the backlog, keep real time
                    self.counters["late_steps"] += 1
                    next_step = now + dt
                    break
            self._apply_scheduled(now)
            self._check_state(now)
            if now >= next_hb:
                self._send(self._heartbeat())
                next_hb = now + 1.0
            self._stream(now)
            self._flush_acks(now)
            if self.track_sock is not None and now >= next_track:
                self._send_tracks(now)
                next_track = max(next_track + self.track_period, now - self.track_period)
            if self.gt is not None and now >= next_log:
                self._log_truth(now)
                next_log = max(next_log + log_period, now - log_period)
            if self.cfg.exit_with_parent and now >= next_parent:
                next_parent = now + 1.0
                if os.getppid() != self._parent:
                    log.warning("parent process gone: exiting")
                    self._stop = True

    # ----------------------------------------------------------------- physics
    def _physics(self, now: float, dt: float) -> None:
        for ev in self.model.step(now, dt):
            self._statustext(ev, now)

    def mission_time(self, now: float) -> float | None:
        t0 = self.model.offboard_started_at
        return None if t0 is None else now - t0

    def _apply_scheduled(self, now: float) -> None:
        t = self.mission_time(now)
        while self.scheduled and t is not None and t >= self.scheduled[0].at:
            sf = self.scheduled.pop(0)
            self.faults.apply(sf.request, now)
            self._sync_faults()
            log.info("scheduled fault at t=%.2f: %s", t, sf.request)
            if self.gt:
                self.gt.event(time.time(), now, "fault", json.dumps(sf.request))

    def _sync_faults(self) -> None:
        self.model.refuse_arm = self.faults.refuse_arm
        self.model.refuse_offboard = self.faults.refuse_offboard
        self.model.wind = enu_to_ned(np.asarray(self.faults.wind, float))

    def _state_key(self) -> tuple:
        m = self.model
        return (m.armed, m.mode, m.landed)

    def _check_state(self, now: float, force: bool = True) -> None:
        key = self._state_key()
        if key == self._last_state:
            return
        first = self._last_state is None
        self._last_state = key
        if self.gt is not None:
            if self.model.offboard_started_at is not None and self.gt.t0 is None:
                self.gt.start_clock(self.model.offboard_started_at)
            self.gt.event(time.time(), now, "state",
                          f"armed={key[0]} mode={self.model.mode_name} "
                          f"landed={px4.LANDED_NAMES.get(key[2], key[2])}")
        if not first and force:
            log.info("state: armed=%s mode=%s landed=%s", key[0], self.model.mode_name,
                     px4.LANDED_NAMES.get(key[2], key[2]))
            self._send(self._heartbeat())
            self._send(self._message(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, now))

    # ------------------------------------------------------------------- links
    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if self.faults.link_down(time.monotonic()) or self.sock is None:
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        for addr in dict.fromkeys([*self.targets, *self.peers]):
            try:
                self.sock.sendto(buf, addr)
            except OSError:  # nobody listening yet (ICMP unreachable), buffer full...
                pass

    def _drain_mavlink(self, now: float) -> None:
        for _ in range(MAX_DATAGRAMS_PER_TICK):
            try:
                data, anc, _, addr = self.sock.recvmsg(65_535, self._anc_size)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable reported on a later recv
                continue
            stamp = kernel_stamp(anc) if anc else None
            rx_unix = time.time() if stamp is None else stamp
            if self.faults.link_down(now):
                self._link_was_down = True
                continue
            new_peer = addr not in self.peers and addr not in self.targets
            self.peers[addr] = now
            self.peers.move_to_end(addr)
            if new_peer:  # greet at once: MAVSDK discovers the vehicle on its heartbeat
                log.info("new peer %s:%d", addr[0], addr[1])
                self._send(self._heartbeat())
                self._send(self._message(M.MAVLINK_MSG_ID_SYS_STATUS, now))
                self._send(self._message(M.MAVLINK_MSG_ID_HOME_POSITION, now))
            while len(self.peers) > MAX_PEERS:
                self.peers.popitem(last=False)
            parser = self.parsers.get(addr)
            if parser is None:
                parser = mavlink.MAVLink(None, 0, 0)
                parser.robust_parsing = True
                self.parsers[addr] = parser
                for old in list(self.parsers)[:-MAX_PEERS]:
                    self.parsers.pop(old, None)
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - hostile bytes must never stop the vehicle
                self.counters["bad_datagrams"] += 1
                msgs = []
            if parser.buf_index < len(parser.buf):
                # A datagram holds whole messages: a partial one left over is junk, and
                # must not swallow the next datagram (a fake length byte could).
                self.counters["bad_datagrams"] += 1
            _reset_parser(parser)
            for msg in msgs:
                try:
                    self._handle(msg, now, rx_unix)
                except Exception:  # noqa: BLE001
                    log.exception("error handling %s", msg.get_type())

    def _handle(self, msg, now: float, rx_unix: float | None = None) -> None:
        """One MAVLink message received at monotonic `now` (kernel stamp `rx_unix`, UNIX s)."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters["bad_datagrams"] += 1
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system in (0, SYSID):
                self._setpoint(msg, now, rx_unix)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, SYSID) and msg.target_component in (0, COMPID):
                self._command(msg, now)
        elif kind == "PARAM_REQUEST_READ":
            if msg.target_system in (0, SYSID):
                self._param_read(msg)
        elif kind == "PARAM_REQUEST_LIST":
            if msg.target_system in (0, SYSID):
                for name in self.params.order:
                    self._send(self._param_value(name))
        elif kind == "PARAM_SET":
            if msg.target_system in (0, SYSID):
                self._param_set(msg, now)
        elif kind == "SET_MODE":  # legacy mode change
            if msg.target_system == SYSID and msg.base_mode & 1:
                main, sub = px4.split_custom_mode(msg.custom_mode)
                res, ev = self.model.set_mode(now, main, sub)
                if ev:
                    self._statustext(ev, now)

    # -------------------------------------------------------------- setpoints
    def _setpoint(self, msg, now: float, rx_unix: float | None = None) -> None:
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        self.counters["setpoints"] += 1

        def axes(values, shift: int) -> np.ndarray:
            v = np.array(values, float)
            ignored = [(mask >> (shift + i)) & 1 for i in range(3)]
            v[np.array(ignored, bool)] = np.nan
            v[~np.isfinite(v)] = np.nan
            return v

        pos = axes((msg.x, msg.y, msg.z), 0)
        vel = axes((msg.vx, msg.vy, msg.vz), 3)
        acc = axes((msg.afx, msg.afy, msg.afz), 6)
        yaw = None if mask & flight.IGNORE_YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
        yaw_rate = (None if mask & flight.IGNORE_YAW_RATE or not math.isfinite(msg.yaw_rate)
                    else float(msg.yaw_rate))
        if self.gt is not None:
            unix = time.time()
            self.gt.setpoint(unix, now, frame, mask, pos, vel, yaw,
                             unix if rx_unix is None else rx_unix)
        if frame not in flight.SETPOINT_FRAMES:
            return  # not a frame PX4's local offboard accepts
        m = self.model
        if frame in (flight.FRAME_BODY_NED, flight.FRAME_BODY_OFFSET_NED):
            c, s = math.cos(m.yaw), math.sin(m.yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            vel, acc = rot @ vel, rot @ acc
            if frame == flight.FRAME_BODY_OFFSET_NED:
                pos = rot @ pos + m.position
        elif frame == flight.FRAME_LOCAL_OFFSET_NED:
            pos = pos + m.position
        m.receive_setpoint(flight.Setpoint(now, mask, pos, vel, acc, yaw, yaw_rate))

    # --------------------------------------------------------------- commands
    def _command(self, msg, now: float) -> None:
        self.counters["commands"] += 1
        if msg.get_type() == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7]
        else:  # COMMAND_INT: x/y are degE7 ints, z a float
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        p = [float(v) for v in p]
        cmd = int(msg.command)
        m = self.model
        ev: flight.Event | None = None
        after: list = []
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(_finite(p[1], 0.0) - flight.FORCE_MAGIC) < 0.5
            if _finite(p[0], 0.0) >= 0.5:
                res, ev = m.arm(now, force)
            else:
                res, ev = m.disarm(now, force)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            res, ev = m.takeoff(now, p[6], self.home_amsl)
        elif cmd == M.MAV_CMD_NAV_LAND:
            res, ev = m.land(now)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res, ev = m.return_to_launch(now)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            base, main, sub = _int_param(p[0]), _int_param(p[1]), _int_param(p[2]) or 0
            if base is None or main is None or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                res = flight.DENIED
            else:
                res, ev = m.set_mode(now, main, sub)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(_int_param(p[0]), p[1], now)
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _int_param(p[0])
            res = flight.ACCEPTED if mid is not None else flight.DENIED
            if mid is not None:
                iv = self.intervals.get(mid)
                us = 1_000_000 if mid == 0 else (-1 if iv is None else int(iv * 1e6))
                if mid not in self.intervals and mid != 0:
                    us = 0
                after.append(self.mav.message_interval_encode(mid, us))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = _int_param(p[0])
            reply = self._message(mid, now) if mid is not None else None
            res = flight.ACCEPTED if reply is not None else flight.DENIED
            if reply is not None:
                after.append(reply)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            res = flight.ACCEPTED
            after.append(self._autopilot_version())
        else:
            res = flight.UNSUPPORTED
            log.info("unsupported command %d from %d/%d", cmd, msg.get_srcSystem(),
                     msg.get_srcComponent())
        if ev is not None:
            self._statustext(ev, now)
        if self.gt is not None and cmd not in (M.MAV_CMD_REQUEST_MESSAGE,
                                               M.MAV_CMD_SET_MESSAGE_INTERVAL):
            self.gt.event(time.time(), now, "command", f"cmd={cmd} result={res}")
        self._check_state(now)  # the new state's heartbeat goes out before the ack
        ack = self.mav.command_ack_encode(cmd, res, 0, 0, msg.get_srcSystem(),
                                          msg.get_srcComponent())
        self._queue_ack(ack, now)
        for reply in after:
            self._send(reply)

    def _queue_ack(self, ack, now: float) -> None:
        if self.faults.ack_drop > 0 and self.rng.random() < self.faults.ack_drop:
            self.counters["acks_dropped"] += 1
            return
        if self.faults.ack_delay > 0:
            self.pending_acks.append((now + self.faults.ack_delay, ack))
            self.pending_acks.sort(key=lambda x: x[0])
        else:
            self._send(ack)

    def _flush_acks(self, now: float) -> None:
        while self.pending_acks and self.pending_acks[0][0] <= now:
            self._send(self.pending_acks.pop(0)[1])

    def _set_interval(self, mid: int | None, interval_us: float, now: float) -> int:
        if mid is None or not math.isfinite(interval_us):
            return flight.DENIED
        if mid not in DEFAULT_INTERVALS:
            log.debug("SET_MESSAGE_INTERVAL for message %d: not produced", mid)
            return flight.ACCEPTED if mid == 0 else flight.UNSUPPORTED
        if interval_us < 0:
            self.intervals[mid] = None
            self.next_due.pop(mid, None)
            return flight.ACCEPTED
        iv = DEFAULT_INTERVALS[mid] if interval_us == 0 else max(interval_us / 1e6, 0.002)
        self.intervals[mid] = iv
        self.next_due[mid] = now
        return flight.ACCEPTED

    # ------------------------------------------------------------- parameters
    def _param_value(self, name: str) -> mavlink.MAVLink_param_value_message:
        spec = self.params.specs[name]
        raw = px4.encode_param(self.params[name], spec.kind)
        return self.mav.param_value_encode(name.encode(), raw, spec.kind, len(self.params),
                                           self.params.index(name))

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _param_read(self, msg) -> None:
        name = self._param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(self.params):
                name = self.params.order[msg.param_index]
            else:
                return
        if name in self.params.specs:
            self._send(self._param_value(name))

    def _param_set(self, msg, now: float) -> None:
        name = self._param_name(msg.param_id)
        spec = self.params.specs.get(name)
        if spec is None:
            return  # PX4 stays silent on unknown names (the client times out)
        try:
            value = self.params.set(name, px4.decode_param(msg.param_value, spec.kind))
        except ValueError:
            value = self.params[name]
        log.info("param %s = %g", name, value)
        if self.gt is not None:
            self.gt.event(time.time(), now, "param", f"{name}={value:g}")
        self._send(self._param_value(name))

    # -------------------------------------------------------------- telemetry
    def _stream(self, now: float) -> None:
        frozen = self.faults.telemetry_frozen(now)
        if frozen and self._frozen is None:
            self._frozen = self._snapshot()
            if self.gt:
                self.gt.event(time.time(), now, "telemetry", "frozen")
        elif not frozen and self._frozen is not None:
            self._frozen = None
            if self.gt:
                self.gt.event(time.time(), now, "telemetry", "resumed")
        link_down = self.faults.link_down(now)
        if link_down != self._link_was_down and self.gt:
            self.gt.event(time.time(), now, "link", "down" if link_down else "up")
        self._link_was_down = link_down
        for mid, due in list(self.next_due.items()):
            if now < due:
                continue
            iv = self.intervals.get(mid)
            if iv is None:
                continue
            self.next_due[mid] = max(due + iv, now - iv)
            if mid in POSITION_MESSAGES and frozen and self.faults.freeze_mode == "stop":
                continue
            msg = self._message(mid, now)
            if msg is not None:
                self._send(msg)

    def _snapshot(self) -> dict:
        m = self.model
        return {"position": m.position.copy(), "velocity": m.velocity.copy(),
                "acceleration": m.acceleration.copy(), "yaw": m.yaw}

    def _kinematics(self) -> dict:
        return self._frozen if self._frozen is not None else self._snapshot()

    def _geodetic(self, ned: np.ndarray) -> tuple[int, int, int]:
        lat = self.lat0 + math.degrees(ned[0] / EARTH_RADIUS)
        lon = self.lon0 + math.degrees(ned[1] / (EARTH_RADIUS * math.cos(math.radians(self.lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((self.alt0 - ned[2]) * 1000))

    def _boot_ms(self, now: float) -> int:
        return int((now - self.boot) * 1000) & 0xFFFFFFFF

    def _heartbeat(self):
        m = self.model
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if m.armed else 0)
        status = M.MAV_STATE_ACTIVE if m.armed else M.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                         m.mode, status, 3)

    def _autopilot_version(self):
        return self.mav.autopilot_version_encode(
            CAPABILITIES, FIRMWARE_VERSION, 0, 0, 0, list(b"mockpx4\x00"), [0] * 8, [0] * 8,
            0, 0, 0x4D4F434B)

    def _message(self, mid: int, now: float):
        """The current value of a message (None if the mock does not produce it)."""
        m = self.model
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            healthy = m.healthy(now)
            present = SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
            health = SENSORS if healthy else SENSORS & ~M.MAV_SYS_STATUS_SENSOR_GPS
            if healthy:
                health |= M.MAV_SYS_STATUS_PREARM_CHECK
            return self.mav.sys_status_encode(present, present, health, 200, 16_200, -1, 90,
                                              0, 0, 0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return self.mav.extended_sys_state_encode(0, m.landed)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self._geodetic(m.home)
            h = m.home
            return self.mav.home_position_encode(lat, lon, alt, float(h[0]), float(h[1]),
                                                 float(h[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0,
                                                 0.0, int((now - self.boot) * 1e6))
        k = self._kinematics()
        p, v, yaw = k["position"], k["velocity"], k["yaw"]
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return self.mav.local_position_ned_encode(self._boot_ms(now), *map(float, p),
                                                      *map(float, v))
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self._geodetic(p)
            rel = int(round((m.home[2] - p[2]) * 1000))
            cms = [int(round(max(min(x * 100, 32767), -32768))) for x in v]
            hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
            return self.mav.global_position_int_encode(self._boot_ms(now), lat, lon, alt, rel,
                                                       *cms, hdg)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            a = k["acceleration"]
            c, s = math.cos(yaw), math.sin(yaw)
            fwd, right = c * a[0] + s * a[1], -s * a[0] + c * a[1]
            roll = math.atan2(right, flight.GRAVITY)
            pitch = -math.atan2(fwd, flight.GRAVITY)
            return self.mav.attitude_encode(self._boot_ms(now), roll, pitch, yaw, 0.0, 0.0, 0.0)
        if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = self._geodetic(p)
            fix = 3 if m.healthy(now) else 0
            speed = int(round(math.hypot(v[0], v[1]) * 100))
            cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100)) % 36000
            return self.mav.gps_raw_int_encode(int((now - self.boot) * 1e6), fix, lat, lon, alt,
                                               80, 120, min(speed, 65534), cog, 14)
        return None

    def _statustext(self, ev: flight.Event, now: float) -> None:
        log.info("statustext: %s", ev.text)
        if self.gt is not None:
            self.gt.event(time.time(), now, "statustext", ev.text)
        self._send(self.mav.statustext_encode(ev.severity, ev.text.encode()[:50]))

    # ------------------------------------------------------------- tracks/log
    def vehicle_enu(self) -> tuple[np.ndarray, np.ndarray]:
        return ned_to_enu(self.model.position), ned_to_enu(self.model.velocity)

    def _send_tracks(self, now: float) -> None:
        t = self.mission_time(now)
        p_enu, _ = self.vehicle_enu()
        for data in self.perception.datagrams(-1.0 if t is None else t, p_enu, time.time()):
            if self.faults.tracks_drop > 0 and self.rng.random() < self.faults.tracks_drop:
                self.counters["tracks_dropped"] += 1
                continue
            if self.faults.tracks_corrupt > 0 and self.rng.random() < self.faults.tracks_corrupt:
                data = self.perception.corrupt(data)
                self.counters["tracks_corrupted"] += 1
            for addr in self.cfg.tracks_to:
                try:
                    self.track_sock.sendto(data, addr)
                    self.counters["tracks_sent"] += 1
                except OSError:
                    pass

    def _log_truth(self, now: float) -> None:
        p, v = self.vehicle_enu()
        self.gt.trajectory(now, p, v)
        if len(self.world):
            t = self.mission_time(now)
            obs = self.world.at(-1.0 if t is None else t)
            self.gt.obstacles(now, obs.ids, obs.position, obs.radius)
        self.gt.flush()

    # ---------------------------------------------------------------- control
    def _drain_control(self, now: float) -> None:
        for _ in range(64):
            try:
                data, addr = self.control.recvfrom(CONTROL_MAX)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            reply = self.handle_control(data, now)
            try:
                self.control.sendto(json.dumps(reply).encode(), addr)
            except OSError:
                pass

    def handle_control(self, data: bytes, now: float) -> dict:
        """One control-port request (JSON object) -> the JSON reply (see docs/mock-vehicle.md)."""
        try:
            req = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError):
            return {"ok": False, "error": "request is not UTF-8 JSON"}
        if not isinstance(req, dict):
            return {"ok": False, "error": "request is not a JSON object"}
        rid = req.pop("id", None)
        cmd = req.pop("cmd", None)
        try:
            reply = self._control(cmd, req, now)
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": str(exc).strip("'\"")}
        if rid is not None:
            reply["id"] = rid
        return reply

    def _control(self, cmd, req: dict, now: float) -> dict:
        if cmd == "status":
            return self.status(now)
        if cmd == "ping":
            return {"ok": True}
        if cmd == "fault":
            applied = self.faults.apply(req, now)
            self._sync_faults()
            log.info("fault: %s", applied)
            if self.gt:
                self.gt.event(time.time(), now, "fault", json.dumps(applied))
            return {"ok": True, "faults": self.faults.to_dict(now)}
        if cmd == "clear":
            self.faults.clear()
            self._sync_faults()
            if self.gt:
                self.gt.event(time.time(), now, "fault", "cleared")
            return {"ok": True, "faults": self.faults.to_dict(now)}
        if cmd == "param":
            name, value = req.get("name"), req.get("value")
            if name not in self.params.specs:
                raise ValueError(f"param: unknown name {name!r}")
            if value is not None:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"param: value {value!r} is not a number")
                self.params.set(name, float(value))
            return {"ok": True, "name": name, "value": self.params[name]}
        raise ValueError(f"unknown cmd {cmd!r} (status, fault, clear, param, ping)")

    def status(self, now: float | None = None) -> dict:
        now = time.monotonic() if now is None else now
        m = self.model
        p_enu, v_enu = self.vehicle_enu()
        sp_age = None if m.setpoint is None else now - m.setpoint.time
        return {
            "ok": True, "mode": m.mode_name, "custom_mode": m.mode, "armed": m.armed,
            "landed_state": px4.LANDED_NAMES.get(m.landed, str(m.landed)), "in_air": m.in_air,
            "healthy": m.healthy(now),
            "position_ned": m.position.tolist(), "velocity_ned": m.velocity.tolist(),
            "position_enu": p_enu.tolist(), "velocity_enu": v_enu.tolist(),
            "yaw_deg": math.degrees(m.yaw), "mission_time": self.mission_time(now),
            "setpoint_age": sp_age, "peers": [f"{a[0]}:{a[1]}" for a in self.peers],
            "mavlink_port": self.mavlink_port, "counters": dict(self.counters),
            "faults": self.faults.to_dict(now),
            "params": dict(self.params.values),
        }
