"""The mock vehicle's event loop: MAVLink 2 over UDP, physics, telemetry, tracks, control.

One thread, one `select` loop: received datagrams are handled at once, the plant steps at
a fixed rate in real time (catching up if the loop was late), telemetry streams at their
message intervals, and every state change (armed, mode, landed state) sends an extra
HEARTBEAT at once. This module is the only MAVLink-speaking code of the project.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import socket
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from vosc_mission.core.frames import enu_to_ned
from vosc_mission.core.world import World
from vosc_mission.vehicle.mock import flight, px4
from vosc_mission.vehicle.mock.config import MockConfig
from vosc_mission.vehicle.mock.control import ControlPort
from vosc_mission.vehicle.mock.estimate import EstimateError
from vosc_mission.vehicle.mock.faults import Faults
from vosc_mission.vehicle.mock.groundtruth import GroundTruthLog
from vosc_mission.vehicle.mock.perception import Perception
from vosc_mission.vehicle.mock.receive import MavlinkReceiver
from vosc_mission.vehicle.mock.telemetry import TelemetrySender
from vosc_mission.vehicle.mock.transport import (  # noqa: F401 (SO_TIMESTAMPNS, kernel_stamp: tests)
    COMPID,
    DEFAULT_INTERVALS,
    SO_TIMESTAMPNS,
    SYSID,
    M,
    enable_kernel_stamps,
    is_loopback,
    kernel_stamp,
    udp_socket,
)

if TYPE_CHECKING:
    from vosc_mission.mission import Mission

log = logging.getLogger("vosc.mock")


class MockVehicle(MavlinkReceiver, TelemetrySender, ControlPort):
    """A PX4-like vehicle on a UDP socket. `open()`, then `run()` until `request_stop()`.

    Usable in a thread (`run` blocks; `request_stop` is thread-safe) or as the process
    `python -m vosc_mission.vehicle.mock`.
    """

    def __init__(self, config: MockConfig, mission: Mission | None = None,
                 world: World | None = None, origin_enu: np.ndarray | None = None) -> None:
        """`mission` (else config.mission's file) places the vehicle below its first
        waypoint; `world` (else the mission's) is what its perception reports;
        `origin_enu` (m, default 0) is where the vehicle's local origin lies in the
        mission's frame (a fleet vehicle whose origin is its home, as PX4's EKF origin):
        MAVLink reports positions from it, the ground truth and perception stay in the
        mission's frame."""
        self.cfg = config
        self.boot = time.monotonic()
        self._stop = False
        self.mission = mission
        # mission time of the world (None: this vehicle's own, from its first OFFBOARD);
        # a fleet's vehicles share one (vehicle/mock/fleet.py)
        self.world_clock: Callable[[float], float | None] | None = None
        start_enu = np.zeros(3)
        max_accel = config.max_accel
        sensing, noise, track_rate = math.inf, 0.0, 20.0
        if self.mission is None and config.mission is not None:
            from vosc_mission.mission import load_mission

            self.mission = load_mission(config.mission)  # MissionError -> caller (exit 2)
        if world is None:
            world = (World.free((), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
                     if self.mission is None else self.mission.world(config.seed))
        if self.mission is not None:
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
        self.origin_enu = np.zeros(3) if origin_enu is None else np.asarray(origin_enu, float)
        self._origin_ned = enu_to_ned(self.origin_enu)
        self.model = flight.FlightModel(
            position=enu_to_ned(start_enu - self.origin_enu), params=self.params, lag=config.lag,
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
        self.estimate = None
        if config.position_sigma is not None and config.estimate_drift is not None:
            rng = np.random.default_rng(None if config.seed is None else [config.seed, 1])
            self.estimate = EstimateError(config.position_sigma, config.estimate_drift, rng)
        self._link_was_down = False
        self._parent = os.getppid()

    # ------------------------------------------------------------------ set-up
    def open(self) -> tuple[int, int]:
        """Bind the sockets; returns (mavlink_port, control_port). OSError if a bind fails."""
        self.sock = udp_socket(self.cfg.bind)
        self._anc_size = enable_kernel_stamps(self.sock)
        self.control = udp_socket(self.cfg.control_bind)
        if self.cfg.tracks_to:
            v6 = any(":" in host for host, _ in self.cfg.tracks_to)
            self.track_sock = socket.socket(socket.AF_INET6 if v6 else socket.AF_INET,
                                            socket.SOCK_DGRAM)
            self.track_sock.setblocking(False)
            hosts = [host for host, _ in self.cfg.tracks_to]
            if all(map(is_loopback, hosts)) and (not v6 or all(":" in h for h in hosts)):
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
        self.begin()
        while not self._stop:
            timeout = min(max(self.next_wake() - time.monotonic(), 0.0), 0.05)
            try:
                ready, _, _ = select.select(self.sockets(), [], [], timeout)
            except InterruptedError:  # pragma: no cover - signal during select
                continue
            self.serve(ready, time.monotonic())

    def sockets(self) -> list[socket.socket]:
        """The sockets the loop waits on (MAVLink, control)."""
        assert self.sock is not None and self.control is not None, "call open() first"
        return [self.sock, self.control]

    def begin(self, now: float | None = None) -> None:
        """Start the loop's clocks (physics, heartbeat, tracks, logs) at monotonic `now`."""
        now = time.monotonic() if now is None else now
        self._dt = 1.0 / self.cfg.rate
        self._next_step, self._next_track = now + self._dt, now
        self._next_log, self._log_period = now, 1.0 / self.cfg.log_rate
        self._next_hb, self._next_parent = now, now + 1.0
        self._check_state(now, force=False)

    def next_wake(self) -> float:
        """Monotonic time of the next thing due (physics, telemetry, tracks, log, ack)."""
        return min(self._next_step, self._next_hb,
                   min(self.next_due.values(), default=self._next_hb),
                   self._next_track if self.track_sock else math.inf,
                   self._next_log if self.gt else math.inf,
                   self.pending_acks[0][0] if self.pending_acks else math.inf)

    def serve(self, ready: list, now: float) -> None:
        """One turn of the loop: the ready sockets among `ready`, then whatever is due."""
        if self.sock in ready:
            self._drain_mavlink(now)
        if self.control in ready:
            self._drain_control(now)
        # Physics at a fixed step, in real time.
        steps = 0
        while self._next_step <= now:
            self._physics(self._next_step, self._dt)
            self._next_step += self._dt
            steps += 1
            if steps > 50:  # the loop stalled: drop the backlog, keep real time
                self.counters["late_steps"] += 1
                self._next_step = now + self._dt
                break
        self._apply_scheduled(now)
        self._check_state(now)
        if now >= self._next_hb:
            self._send(self._heartbeat())
            self._next_hb = now + 1.0
        self._stream(now)
        self._flush_acks(now)
        if self.track_sock is not None and now >= self._next_track:
            self._send_tracks(now)
            self._next_track = max(self._next_track + self.track_period, now - self.track_period)
        if self.gt is not None and now >= self._next_log:
            self._log_truth(now)
            self._next_log = max(self._next_log + self._log_period, now - self._log_period)
        if self.cfg.exit_with_parent and now >= self._next_parent:
            self._next_parent = now + 1.0
            if os.getppid() != self._parent:
                log.warning("parent process gone: exiting")
                self._stop = True

    # ----------------------------------------------------------------- physics
    def _physics(self, now: float, dt: float) -> None:
        if self.estimate is not None:
            self.estimate.advance(now)
            self.model.estimate_offset = self.estimate.position
        for ev in self.model.step(now, dt):
            self._statustext(ev, now)

    def mission_time(self, now: float) -> float | None:
        t0 = self.model.offboard_started_at
        return None if t0 is None else now - t0

    def world_time(self, now: float) -> float | None:
        """The obstacles' mission time at monotonic `now` (None: not started, still)."""
        return self.mission_time(now) if self.world_clock is None else self.world_clock(now)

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
