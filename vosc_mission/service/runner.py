"""The fly-mission service: connect, take off, fly the route in offboard, end safely.

One asyncio task runs the flight sequence (service.sequence); the setpoint loop inside it
runs on absolute deadlines of period 1/rate (service.deadline). Track datagrams wake the
loop at once: they are decoded on arrival, and a setpoint that answers new tracks may go
out up to `pull_ms` before its slot (never more, so interval jitter stays below pull_ms),
which bounds the track-to-setpoint latency by one period minus pull_ms. The grid itself
drifts slowly to sit just after a periodic feed's arrivals (service/timing.py). Every
setpoint is shaped by the step the simulator flies too (service.step); the track feed's
health is watched by service.feedhealth, the summary made by service.flightstats.
docs/service.md has details.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import logging
import math
import signal
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import numpy as np

from vosc_mission.core.clearance import ClearanceMonitor
from vosc_mission.core.coast import CoastParams
from vosc_mission.core.frames import ned_to_enu
from vosc_mission.core.goal import GoalMonitor, GoalRule
from vosc_mission.core.rangefloor import RangeParams
from vosc_mission.core.route import RouteMonitor
from vosc_mission.core.tracking import TrackingParams, TrackTable
from vosc_mission.core.types import Planner
from vosc_mission.envelope import Envelope
from vosc_mission.mission import Mission
from vosc_mission.service.config import ExitCode, ServiceConfig
from vosc_mission.service.deadline import DeadlineLoop, _Cmd, default_mission_timeout
from vosc_mission.service.feedhealth import FeedHealth
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.flightstats import STATS_WINDOW, FlightStats
from vosc_mission.service.outcome import Abort, FlightResult
from vosc_mission.service.receiver import TrackIntake, TrackReceiver
from vosc_mission.service.sequence import FlightSequence
from vosc_mission.service.status import FlightStatus
from vosc_mission.service.step import (
    MAX_LATE_DECISIONS,
    MAX_PLANNER_FAILURES,
    StepLimits,
    StepState,
    step_limits,
)
from vosc_mission.service.virtual import VirtualObstacles
from vosc_mission.service.watchdog import LoopWatchdog
from vosc_mission.vehicle.link import VehicleLink, VehicleState
from vosc_mission.viz.recorder import SceneRecorder, flight_scene_hz  # viz: the scene channels

__all__ = ["MAX_LATE_DECISIONS", "MAX_PLANNER_FAILURES", "Abort", "FlightResult",
           "FlightService", "default_mission_timeout"]

log = logging.getLogger(__name__)


class FlightService(FlightSequence, DeadlineLoop, FeedHealth, FlightStats):
    """Flies one mission through one VehicleLink; `await run()` returns a FlightResult."""

    def __init__(self, mission: Mission, cfg: ServiceConfig, link: VehicleLink,
                 receiver: TrackReceiver, planner: Planner, flight_log: FlightLog,
                 virtual: VirtualObstacles | None = None,
                 make_planner: Callable[[Mission], Planner] | None = None) -> None:
        self.mission = mission
        self.virtual = virtual
        self.make_planner = make_planner  # rebuilds the planner for PX4's limits at connect
        self.envelope = Envelope()
        # the feed-forward's bounds stay the mission's as loaded (PX4's limits refit the rest)
        self._feedforward = step_limits(mission, feedforward=cfg.accel_feedforward).feedforward
        self.clearance = ClearanceMonitor(mission.vehicle.body_radius)
        self.arrival = GoalMonitor(mission.goal, GoalRule(
            tolerance=mission.planner.goal_tolerance,
            settle_radius=max(cfg.goal_settle_radius, mission.planner.goal_tolerance)))
        self.cfg = cfg
        self.link = link
        self.receiver = receiver
        self.planner = planner
        self.log = flight_log
        self.scene = SceneRecorder(mission.vehicle, mission.planner, flight_log.mcap,
                                   rate_hz=flight_scene_hz())  # viz
        # waypoint passage along the route (progress-based), listed in the summary
        self.route_monitor = RouteMonitor(mission.route, mission.vehicle, mission.planner,
                                          mission.waypoints)
        noise = mission.perception.position_noise
        self.table = TrackTable(TrackingParams(
            capacity=cfg.track_capacity, max_age=cfg.track_max_age,
            meas_std=noise if noise > 0 else TrackingParams.meas_std,
        ))
        self.intake = TrackIntake(receiver, self.table, cfg.track_max_age, cfg.track_max_future,
                                  on_track=self._on_track)
        self.period = 1.0 / cfg.rate_hz
        self.limits = self._step_limits()  # what shapes every setpoint (service.step)
        self._step_state = StepState()  # carried from one sent setpoint to the next
        self.pull = min(cfg.pull_ms * 1e-3, 0.45 * self.period)
        self.watchdog = LoopWatchdog(
            brake=link.emergency_brake, hold=link.emergency_hold,
            brake_after=max(cfg.stall_brake, 3.0 * self.period), hold_after=cfg.stall_hold,
            on_event=lambda name, f: self.log.event(name, self._mission_t(), **f),
        )
        self._stop = asyncio.Event()
        self._force = False
        self._waiter: asyncio.Future | None = None
        self._t0: float | None = None  # loop time of offboard start
        self._own_cov_seen = False  # the autopilot's position covariance logged once
        self.range_params = RangeParams()
        self._range_offsets: list[float] | None = None  # min, max range - estimate height, m
        self._offboard = False
        self._offboard_attempted = False
        self._armed_by_us = False
        self._arm_attempted = False
        self._last_sent: _Cmd | None = None  # for status()
        self._last_send = -math.inf
        self._last_slot_send = -math.inf  # loop time of the last slot send (not a track one)
        self._last_yaw = 0.0
        self._feed_warned = False
        # the last obstacle picture (unix s, Obstacles) and, once the perception is lost,
        # the coast on it: (unix s it began, the loss's reason)
        self._picture: tuple[float, Any] | None = None
        self._coast: tuple[float, str] | None = None
        self.coast_params = CoastParams(max_s=cfg.tracks_coast)
        # Statistics over the last STATS_WINDOW samples: memory stays bounded on long flights
        # and under floods of valid tracks (one latency sample per answered datagram).
        self._send_times: deque[float] = deque(maxlen=STATS_WINDOW)
        self._latencies: deque[float] = deque(maxlen=STATS_WINDOW)
        self._sent_total = 0
        self._track_sends = 0  # track setpoints (between slots, answering new tracks)
        self._slots = 0  # slot sends
        self._plan_times: deque[float] = deque(maxlen=200)
        self._lead_s = 0.004
        self._plan_all: deque[float] = deque(maxlen=STATS_WINDOW)
        self._arrivals: deque[float] = deque(maxlen=512)  # loop-clock arrivals of answered tracks
        self._shift_left = 0.0  # s of grid shift still to apply
        self._shifted = 0.0  # s of grid shift applied in total
        self._events = Counter()
        self._cycles = 0
        self._late = 0
        self._pulled = 0
        self.on_phase: Callable[[], None] | None = None  # told at each phase change
        self._phase = "init"
        self._goal = False
        self._last_counters: dict[str, int] = {}
        self._last_counter_log = -math.inf

    @property
    def _phase(self) -> str:
        return self._phase_name

    @_phase.setter
    def _phase(self, name: str) -> None:
        self._phase_name = name
        if self.on_phase is not None:
            self.on_phase()

    def status(self) -> FlightStatus:
        """A read-only snapshot for the command layer's status line (cheap; prints nothing).
        In the mission: what the last setpoint was computed from; before and after it, the
        latest telemetry."""
        c = self._last_sent
        if c is not None and self._phase == "mission":
            pos, vel, mode, seen = c.pos, c.vel, c.setpoint.mode, c.obstacles
        else:
            (pos, vel), mode, seen = self._enu_state(self.link.state()), None, None
        return FlightStatus.of(
            time.monotonic(), self._phase, self._mission_t(), pos, vel, self.mission.goal,
            mode, seen, self.clearance.body_radius, self._sent_total,
            self.receiver.counters["tracks_ok"])

    # ---- helpers ----------------------------------------------------------------
    def _mission_t(self) -> float | None:
        if self._t0 is None:
            return None
        return time.monotonic() - self._t0  # the event loop's clock, readable from any thread

    def _on_track(self, tr: Any, arrival: float) -> None:
        t = self._mission_t()
        self.log.track(-1.0 if t is None else t, arrival, tr)

    def _on_arrival(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(True)

    def _on_signal(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self._stop.is_set():
            self._force = True
            self.log.event("signal_again", self._mission_t(), signal=name)
            log.warning("%s again: not waiting for the vehicle any more", name)
        else:
            self.log.event("signal", self._mission_t(), signal=name)
            log.warning("%s: stopping (offboard off, then %s)", name, self.cfg.on_exit)
        self._stop.set()
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(False)


    async def _guard(self, coro: Any) -> Any:
        """Await coro unless a stop signal comes first (then raise Abort INTERRUPTED)."""
        if self._stop.is_set():
            coro.close()
            raise Abort(ExitCode.INTERRUPTED, "stopped by signal")
        task = asyncio.ensure_future(coro)
        stopper = asyncio.ensure_future(self._stop.wait())
        try:
            done, _ = await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopper.cancel()
        if task in done:
            return task.result()
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
        raise Abort(ExitCode.INTERRUPTED, "stopped by signal")

    def _step_limits(self) -> StepLimits:
        """The setpoint limits of the mission and PX4's box as known now."""
        return dataclasses.replace(step_limits(self.mission, self.envelope, self.period),
                                   feedforward=self._feedforward)

    def _enu_state(self, st: VehicleState) -> tuple[np.ndarray, np.ndarray]:
        return ned_to_enu(st.position_ned), ned_to_enu(st.velocity_ned)

    # ---- sequence ---------------------------------------------------------------
    async def run(self) -> FlightResult:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self._on_signal, sig)
        self.receiver.on_arrival = self._on_arrival
        self.receiver.attach(loop)
        self.link.set_mode_listener(
            lambda m: self.log.event("flight_mode", self._mission_t(), mode=m))
        self.watchdog.start()
        code, reason, touch = ExitCode.OK, "goal reached", True
        self.log.event("start", None, mission=self.mission.name, connect=self.cfg.connect_url,
                       tracks=f"udp://{self.receiver.host}:{self.receiver.port}",
                       rate_hz=self.cfg.rate_hz, on_exit=self.cfg.on_exit)
        try:
            await self._connect()
            await self._fit_to_vehicle()
            await self._prepare()
            await self._fly()
        except Abort as exc:
            code, reason, touch = exc.code, exc.reason, exc.touch
        except Exception as exc:  # a bug: still leave the vehicle safe
            log.exception("unexpected error")
            code, reason = ExitCode.BUG, f"unexpected error: {exc.__class__.__name__}: {exc}"
        self.watchdog.disarm()
        contact = self.clearance.first_contact
        if contact is not None:  # never "ok" after flying through an obstacle
            oid, t_c, c = contact
            reason = (f"CONTACT with {oid} at t = {t_c:.2f} s (clearance {c:.2f} m); then: {reason}")
            if code == ExitCode.OK:
                code = ExitCode.FAILED
        self.log.event("end_of_mission", self._mission_t(), code=int(code), reason=reason)
        try:
            await self._finish(touch)
        except Exception as exc:
            log.exception("safe-ending sequence failed")
            self.log.event("finish_failed", self._mission_t(), error=str(exc))
            if code == ExitCode.OK:
                code, reason = ExitCode.FAILED, f"could not end the flight cleanly: {exc}"
        finally:
            gc.unfreeze()
            self.watchdog.stop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(Exception):
                    loop.remove_signal_handler(sig)
            self.receiver.close()
        summary = self._summary(code, reason)
        self.log.summary(summary)
        self.log.close()
        return FlightResult(code, reason, summary)


    def _count(self, name: str, t: float, **fields: Any) -> None:
        self._events[name] += 1
        n = self._events[name]
        if n <= 3 or n % 100 == 0:
            self.log.event(name, t, count=n, **fields)

