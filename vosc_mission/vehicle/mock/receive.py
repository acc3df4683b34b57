"""What the mock vehicle receives over MAVLink: datagrams, setpoints, commands (acks
queued with the configured delay) and parameter reads and writes."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from vosc_mission.vehicle.mock import flight, px4
from vosc_mission.vehicle.mock.transport import (
    COMPID,
    DEFAULT_INTERVALS,
    MAX_DATAGRAMS_PER_TICK,
    MAX_PEERS,
    SYSID,
    M,
    finite_or,
    int_param,
    kernel_stamp,
    reset_parser,
)

log = logging.getLogger("vosc.mock")


class MavlinkReceiver:
    """MockVehicle's receiving half (a mixin: the state lives in MockVehicle).
    """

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
            reset_parser(parser)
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
            force = abs(finite_or(p[1], 0.0) - flight.FORCE_MAGIC) < 0.5
            if finite_or(p[0], 0.0) >= 0.5:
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
            base, main, sub = int_param(p[0]), int_param(p[1]), int_param(p[2]) or 0
            if base is None or main is None or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                res = flight.DENIED
            else:
                res, ev = m.set_mode(now, main, sub)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(int_param(p[0]), p[1], now)
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int_param(p[0])
            res = flight.ACCEPTED if mid is not None else flight.DENIED
            if mid is not None:
                iv = self.intervals.get(mid)
                us = 1_000_000 if mid == 0 else (-1 if iv is None else int(iv * 1e6))
                if mid not in self.intervals and mid != 0:
                    us = 0
                after.append(self.mav.message_interval_encode(mid, us))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int_param(p[0])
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
