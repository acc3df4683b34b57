"""The mock vehicle's JSON control port: faults, parameters and status for the tests."""

from __future__ import annotations

import json
import logging
import math
import time

from vosc_mission.vehicle.mock import px4
from vosc_mission.vehicle.mock.transport import (
    CONTROL_MAX,
)

log = logging.getLogger("vosc.mock")


class ControlPort:
    """MockVehicle's control port (a mixin: the state lives in MockVehicle).
    """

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
