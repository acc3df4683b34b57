"""What the mock vehicle streams: telemetry at its message intervals (HEARTBEAT, SYS_STATUS,
positions, ...), STATUSTEXT, the perceived tracks and the ground-truth log."""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from vosc_mission.core.frames import ned_to_enu
from vosc_mission.vehicle.mock import flight
from vosc_mission.vehicle.mock.transport import (
    CAPABILITIES,
    EARTH_RADIUS,
    FIRMWARE_VERSION,
    POSITION_MESSAGES,
    RANGE_DOWN,
    RANGE_MAX_CM,
    SENSORS,
    M,
)

log = logging.getLogger("vosc.mock")


class TelemetrySender:
    """MockVehicle's sending half (a mixin: the state lives in MockVehicle).
    """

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
        """What the vehicle reports of itself: its estimate (the truth plus the estimate's
        error, when the mock models one)."""
        m = self.model
        velocity = m.velocity.copy()
        if self.estimate is not None:
            velocity += self.estimate.velocity
        return {"position": m.estimated, "velocity": velocity,
                "acceleration": m.acceleration.copy(), "yaw": m.yaw,
                "height": max(-float(m.position[2]), 0.0)}  # the truth's, as a range sensor

    def _kinematics(self) -> dict:
        return self._frozen if self._frozen is not None else self._snapshot()

    def _geodetic(self, ned: np.ndarray) -> tuple[int, int, int]:
        ned = ned + self._origin_ned  # from the vehicle's local origin to the mission's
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
        if mid == M.MAVLINK_MSG_ID_ODOMETRY:
            return self._odometry(now, p, v, yaw)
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
        if mid == M.MAVLINK_MSG_ID_DISTANCE_SENSOR:  # as SIH's: the true height, 1 cm steps
            cm = min(int(round(k["height"] * 100)), RANGE_MAX_CM)
            return self.mav.distance_sensor_encode(self._boot_ms(now), 0, RANGE_MAX_CM, cm,
                                                   M.MAV_DISTANCE_SENSOR_LASER, 0, RANGE_DOWN, 0)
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
        """Position and velocity in the mission's frame (ENU; origin_enu added)."""
        return (ned_to_enu(self.model.position) + self.origin_enu,
                ned_to_enu(self.model.velocity))

    def _send_tracks(self, now: float) -> None:
        t = self.world_time(now)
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
            t = self.world_time(now)
            obs = self.world.at(-1.0 if t is None else t)
            self.gt.obstacles(now, obs.ids, obs.position, obs.radius)
        self.gt.flush()

    def _odometry(self, now: float, p: np.ndarray, v: np.ndarray, yaw: float):
        """ODOMETRY as PX4 sends it on the API link (local NED, estimator type 8), its pose
        covariance the position variance the mock claims (`position_sigma`, m per axis;
        unknown, NaN first, when None)."""
        sigma = self.cfg.position_sigma
        pose = [math.nan] + [0.0] * 20
        if sigma is not None:
            var = sigma * sigma
            pose = [0.0] * 21
            pose[0] = pose[6] = pose[11] = var  # x, y, z of the row-major upper triangle
        q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        return self.mav.odometry_encode(
            int((now - self.boot) * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED,
            *map(float, p), q, *map(float, v), 0.0, 0.0, 0.0, pose, [math.nan] + [0.0] * 20,
            0, 8, 100)
