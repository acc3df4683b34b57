"""The fly-mission service: connect, take off, fly the route in offboard, end safely.

One asyncio task runs the flight sequence; the setpoint loop inside it runs on absolute
deadlines (period 1/rate). Track datagrams wake the loop at once: they are decoded on
arrival, and a setpoint that answers new tracks may go out up to `pull_ms` before its
slot (never more, so interval jitter stays below pull_ms), which bounds the
track-to-setpoint latency by one period minus pull_ms. The grid itself drifts slowly to
sit just after a periodic feed's arrivals (service/timing.py). docs/service.md has details.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import signal
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vosc_mission.core.clearance import ClearanceMonitor
from vosc_mission.core.feedforward import AccelFeedforward, FeedforwardParams
from vosc_mission.core.frames import enu_to_ned, ned_to_enu, yaw_ned_deg_from_enu_velocity
from vosc_mission.core.goal import GoalMonitor, GoalRule
from vosc_mission.core.route import RouteMonitor
from vosc_mission.core.tracking import TrackingParams, TrackTable
from vosc_mission.core.types import Obstacles, Planner
from vosc_mission.envelope import PX4_LIMIT_PARAMS, Envelope, fit_mission, into_box, unflyable
from vosc_mission.mission import Mission
from vosc_mission.preflight import MIN_CRUISE
from vosc_mission.service import safety
from vosc_mission.service.config import ExitCode, ServiceConfig
from vosc_mission.service.flightlog import FlightLog, stats_ms
from vosc_mission.service.receiver import TrackIntake, TrackReceiver
from vosc_mission.service.status import FlightStatus
from vosc_mission.service.timing import (
    PHASE_EVERY,
    PHASE_MIN_SAMPLES,
    PHASE_STEP_S,
    PHASE_WINDOW_S,
    phase_shift,
)
from vosc_mission.service.virtual import VirtualObstacles, merge
from vosc_mission.service.watchdog import LoopWatchdog
from vosc_mission.vehicle.link import (
    ArmDenied,
    ConnectTimeout,
    LinkCommandError,
    LinkError,
    NoPosition,
    OffboardDenied,
    TakeoffFailed,
    VehicleLink,
    VehicleState,
)
from vosc_mission.viz.recorder import SceneRecorder  # viz: the scene channels

log = logging.getLogger(__name__)

SPIN_S = 0.0012  # s, busy-wait this close to a send time (the selector wakes ~1 ms late)
# s to wait for the vehicle to report OFFBOARD after offboard start was acknowledged: PX4
# SITL shows it 0.65-1.0 s later (measured), MAVSDK gives up streaming after 3 s
OFFBOARD_CONFIRM_S = 3.0
MAX_PLANNER_FAILURES = 25  # consecutive planner errors before giving up (Hold)
MAX_LATE_DECISIONS = 50  # consecutive decisions slower than the period before giving up (Hold)
STATS_WINDOW = 1 << 18  # samples kept for the summary statistics (~1.5 h of setpoints at 50 Hz)


class Abort(Exception):
    """Ends the flight with an exit code. `touch=False`: someone else has the vehicle."""

    def __init__(self, code: ExitCode, reason: str, touch: bool = True) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason
        self.touch = touch


@dataclass
class FlightResult:
    code: ExitCode
    reason: str
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Cmd:
    """One setpoint about to be sent (ENU) with what produced it."""

    t: float
    pos: np.ndarray
    vel: np.ndarray
    cmd: np.ndarray
    planner_v: np.ndarray
    mode: str
    threats: int
    replanned: bool
    obstacles: Obstacles  # the ones in sensing range, handed to the planner
    known: int  # obstacles known at all (tracks and virtual), in range or not
    plan_s: float
    pos_age: float
    answered: list[float]
    goal: bool
    brake: bool
    flight_mode: str


def default_mission_timeout(mission: Mission) -> float:
    """s of mission time allowed: twice the route at cruise speed plus 30 s."""
    length = float(np.sum(np.linalg.norm(np.diff(mission.route, axis=0), axis=1)))
    speed = mission.planner.cruise_speed or mission.vehicle.max_speed
    return 2.0 * length / max(speed, 0.1) + 30.0


class FlightService:
    """Flies one mission through one VehicleLink; `await run()` returns a FlightResult."""

    def __init__(self, mission: Mission, cfg: ServiceConfig, link: VehicleLink,
                 receiver: TrackReceiver, planner: Planner, flight_log: FlightLog,
                 virtual: VirtualObstacles | None = None,
                 make_planner: Callable[[Mission], Planner] | None = None) -> None:
        self.mission = mission
        self.virtual = virtual
        self.make_planner = make_planner  # rebuilds the planner for PX4's limits at connect
        self.envelope = Envelope()
        self.feedforward = (AccelFeedforward(FeedforwardParams(
            max_accel=mission.vehicle.max_accel, speed_limit=mission.vehicle.max_speed))
            if cfg.accel_feedforward else None)
        self.clearance = ClearanceMonitor(mission.vehicle.body_radius)
        self.arrival = GoalMonitor(mission.goal, GoalRule(
            tolerance=mission.planner.goal_tolerance,
            settle_radius=max(cfg.goal_settle_radius, mission.planner.goal_tolerance)))
        self.cfg = cfg
        self.link = link
        self.receiver = receiver
        self.planner = planner
        self.log = flight_log
        self.scene = SceneRecorder(mission.vehicle, mission.planner, flight_log.mcap)  # viz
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
        self._offboard = False
        self._offboard_attempted = False
        self._armed_by_us = False
        self._arm_attempted = False
        self._last_cmd = np.zeros(3)
        self._last_sent: _Cmd | None = None  # for status()
        self._last_send = -math.inf
        self._last_yaw = 0.0
        self._planner_failures = 0
        self._late_decisions = 0
        self._feed_warned = False
        # Statistics over the last STATS_WINDOW samples: memory stays bounded on long flights
        # and under floods of valid tracks (one latency sample per answered datagram).
        self._send_times: deque[float] = deque(maxlen=STATS_WINDOW)
        self._latencies: deque[float] = deque(maxlen=STATS_WINDOW)
        self._sent_total = 0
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
            pos, vel, mode, seen = c.pos, c.vel, c.mode, c.obstacles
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

    async def _sleep_until(self, when: float, wake_on_tracks: bool) -> bool:
        """Sleep until loop time `when`; True if woken early by a track datagram."""
        loop = asyncio.get_running_loop()
        if when <= loop.time():
            return False
        if wake_on_tracks and self.intake.waiting():
            await asyncio.sleep(0)  # let the reader and telemetry callbacks run
            return True
        fut = loop.create_future()
        handle = loop.call_at(when, lambda: fut.done() or fut.set_result(False))
        if wake_on_tracks:
            self._waiter = fut
        try:
            return bool(await fut)
        finally:
            handle.cancel()
            self._waiter = None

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

    async def _connect(self) -> None:
        self._phase = "connect"
        try:
            await self._guard(self.link.connect(self.cfg.connect_url, self.cfg.connect_timeout))
        except ConnectTimeout as exc:
            raise Abort(ExitCode.CONNECT_TIMEOUT, str(exc)) from None
        except LinkError as exc:
            raise Abort(ExitCode.BAD_INPUT, str(exc)) from None
        self.log.event("connected", None, url=self.cfg.connect_url)
        self._phase = "ready"
        try:
            st = await self._guard(self.link.wait_ready(self.cfg.ready_timeout))
        except NoPosition as exc:
            raise Abort(ExitCode.NO_POSITION, str(exc)) from None
        pos, _ = self._enu_state(st)
        self.log.event("ready", None, position_enu=np.round(pos, 3), mode=st.flight_mode,
                       armed=st.armed, in_air=st.in_air)
        if st.armed or st.in_air:
            raise Abort(ExitCode.ALREADY_ARMED,
                        f"vehicle already armed (mode {st.flight_mode}, in air {st.in_air}): "
                        "not taking control; fly it back by hand or land it first", touch=False)

    async def _fit_to_vehicle(self) -> None:
        """Read PX4's speed and acceleration limits; plan and send within them."""
        reader = getattr(self.link, "read_params", None)
        if reader is None:
            return
        params = await self._guard(reader(list(PX4_LIMIT_PARAMS)))
        self.envelope = Envelope.from_params(params)
        fitted, notes = fit_mission(self.mission, self.envelope)
        self.log.event("vehicle_limits", None, params=params, notes=[n for _, n in notes])
        why = unflyable(self.mission, self.envelope, MIN_CRUISE)
        if why is not None:  # before arming: nothing was commanded
            raise Abort(ExitCode.UNFLYABLE, why)
        for _, note in notes:
            log.warning("PX4 limits: %s", note)
        if fitted is not self.mission and self.make_planner is not None:
            self.mission = fitted
            self.planner = self.make_planner(fitted)

    async def _prepare(self) -> None:
        """Arm, take off to the first waypoint (unless it is on the ground), start offboard."""
        start = self.mission.route[0]
        st = self.link.state()
        pos, _ = self._enu_state(st)
        horiz = float(np.linalg.norm(pos[:2] - start[:2]))
        if horiz > 2.0:
            log.warning("vehicle is %.1f m from the first waypoint horizontally", horiz)
            self.log.event("start_offset", None, metres=round(horiz, 2))
        climb = float(start[2] - pos[2])
        self.receiver.counters["before_flight"] += self.intake.discard_waiting()
        self._phase = "arm"
        self._arm_attempted = True
        try:
            await self._guard(self.link.arm())
        except ArmDenied as exc:
            raise Abort(ExitCode.ARM_DENIED, str(exc)) from None
        self._armed_by_us = True
        self.log.event("armed", None)
        # PX4's own takeoff first, also for a route that starts on the ground: an offboard
        # climb from the ground is absorbed by PX4's takeoff ramp (~26 s near the ground on
        # SITL, measured), so the vehicle climbs at least ground_takeoff_m.
        target = max(climb, self.cfg.ground_takeoff_m)
        await self._takeoff(target, pos + np.array([0.0, 0.0, target]))
        self._phase = "offboard_start"
        gc.collect()
        gc.freeze()  # long-lived objects out of the collector's way: shorter pauses in flight
        route = self.mission.route
        self._last_yaw = self._yaw_for(route[1] - route[0], self._last_yaw)
        try:
            for _ in range(3):  # PX4 wants a recent setpoint before the mode switch
                self.link.set_velocity_ned(0.0, 0.0, 0.0, self._last_yaw)
                await self._guard(asyncio.sleep(0.05))
            self._offboard_attempted = True
            await self._guard(self.link.start_offboard())
            self._offboard = True
            waited = await self._confirm_offboard()
        except OffboardDenied as exc:
            raise Abort(ExitCode.OFFBOARD_DENIED, str(exc)) from None
        except LinkCommandError as exc:
            raise Abort(ExitCode.OFFBOARD_DENIED, str(exc)) from None
        self._t0 = asyncio.get_running_loop().time()
        self.watchdog.arm()
        self.log.event("offboard_started", 0.0, confirmed_after_s=round(waited, 3))
        self.intake.process(0.05)
        self.intake.answered()  # latency counts from the first mission setpoint on

    async def _confirm_offboard(self) -> float:
        """Hover setpoints until the vehicle reports OFFBOARD; s waited. The mode shows up to
        ~1 s after the acknowledged start on PX4: until then HOLD is not a takeover."""
        loop = asyncio.get_running_loop()
        t_ack = loop.time()
        while self.link.state().flight_mode != "OFFBOARD":
            waited = loop.time() - t_ack
            if waited > OFFBOARD_CONFIRM_S:
                raise OffboardDenied("offboard start", f"acknowledged, but the vehicle still "
                                     f"reports {self.link.state().flight_mode} after {waited:.1f} s")
            self.link.set_velocity_ned(0.0, 0.0, 0.0, self._last_yaw)
            await self._guard(asyncio.sleep(self.period))
        return loop.time() - t_ack

    async def _takeoff(self, climb: float, start: np.ndarray) -> None:
        self._phase = "takeoff"
        try:
            await self._guard(self.link.takeoff(climb))
        except TakeoffFailed as exc:
            raise Abort(ExitCode.TAKEOFF_FAILED, str(exc)) from None
        self.log.event("takeoff", None, altitude_m=round(climb, 3))
        timeout = self.cfg.takeoff_timeout or (climb / 0.5 + 15.0)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            st = self.link.state()
            pos, vel = self._enu_state(st)
            if (abs(pos[2] - start[2]) < 0.3 and abs(vel[2]) < 0.3 and st.in_air) or (
                st.in_air and st.flight_mode == "HOLD" and pos[2] > start[2] - 0.5
            ):
                self.log.event("takeoff_done", None, z=round(float(pos[2]), 3))
                return
            self.table.set_reference(pos)
            self.intake.process(0.005)
            self.intake.answered()
            if loop.time() > deadline:
                raise Abort(ExitCode.TAKEOFF_FAILED,
                            f"takeoff did not reach {start[2]:.1f} m within {timeout:.0f} s "
                            f"(at {pos[2]:.1f} m, mode {st.flight_mode})")
            await self._guard(asyncio.sleep(0.05))

    # ---- the setpoint loop ------------------------------------------------------
    async def _fly(self) -> None:
        """The setpoint loop: one send per slot, in [slot - pull, slot]; see the module doc."""
        self._phase = "mission"
        loop = asyncio.get_running_loop()
        assert self._t0 is not None
        T, W = self.period, self.pull
        timeout = self.cfg.mission_timeout or default_mission_timeout(self.mission)
        budget = self.cfg.intake_budget_ms * 1e-3
        intake = self.intake
        deadline = loop.time() + T
        while True:
            if self._stop.is_set():
                raise Abort(ExitCode.INTERRUPTED, "stopped by signal")
            earliest = deadline - W
            # Until the planning moment: take tracks in as they come. New tracks move the
            # send to the earliest allowed time of this slot.
            while True:
                target = earliest if intake.has_unanswered() else deadline
                if not await self._sleep_until(target - self._lead(), wake_on_tracks=True):
                    break
                intake.process(budget)
                if self._stop.is_set():
                    raise Abort(ExitCode.INTERRUPTED, "stopped by signal")
            intake.process(budget)
            target = earliest if intake.has_unanswered() else deadline
            cmd = self._compute()
            # Until the send time: tracks arriving now get a fresh plan if there is time.
            while loop.time() < target - SPIN_S:
                if not await self._sleep_until(target - SPIN_S, wake_on_tracks=True):
                    break
                intake.process(budget)
                if intake.has_unanswered() and loop.time() + self._lead() <= deadline:
                    target = max(earliest, loop.time())
                    cmd = self._compute()
            while loop.time() < target:
                pass
            late = loop.time() - deadline
            if target < deadline:
                self._pulled += 1
            self._send(cmd, late)
            if cmd.goal:
                self._goal = True
                self.log.event("goal_reached", cmd.t, position=np.round(cmd.pos, 3),
                               rule=self.arrival.how,
                               distance_m=round(float(np.linalg.norm(self.mission.goal - cmd.pos)), 3))
                return
            if cmd.t > timeout:
                raise Abort(ExitCode.FAILED, f"goal not reached within {timeout:.0f} s of mission time")
            self._log_counters(cmd.t)
            deadline += T
            if self._cycles % PHASE_EVERY == 0:
                self._shift_left = self._phase_shift(deadline)
            if self._shift_left:
                step = max(-PHASE_STEP_S, min(PHASE_STEP_S, self._shift_left))
                deadline += step
                self._shift_left -= step
                self._shifted += step
            now = loop.time()
            if now > deadline + 0.5 * T:  # overran past half of the next slot: skip, count
                missed = math.floor((now - deadline) / T + 0.5)
                self._late += missed
                deadline += missed * T
                self._count("late_step", cmd.t, missed_slots=missed)

    def _phase_shift(self, deadline: float) -> float:
        """Grid shift (s) that puts the slots just after the track feed's arrival phases."""
        now = asyncio.get_running_loop().time()
        arr = np.fromiter((a for a in self._arrivals if now - a < PHASE_WINDOW_S), float)
        if arr.size < PHASE_MIN_SAMPLES:
            return 0.0
        return phase_shift(np.mod(arr - deadline, self.period), self.period)

    def _lead(self) -> float:
        """Planning lead before a send time (s): p95 of recent compute times plus 0.5 ms."""
        return self._lead_s

    def _update_lead(self, compute_s: float) -> None:
        self._plan_times.append(compute_s)
        if len(self._plan_times) >= 5 and (self._cycles % 10 == 0 or compute_s > self._lead_s):
            p95 = float(np.percentile(np.fromiter(self._plan_times, float), 95))
            self._lead_s = min(max(p95 + 0.0005, 0.001), 0.008)

    def _yaw_for(self, v_enu: np.ndarray, fallback: float) -> float:
        yaw = self.mission.yaw
        if isinstance(yaw, str):
            return yaw_ned_deg_from_enu_velocity(v_enu, fallback)
        return safety.yaw_from_heading(float(yaw))

    def _compute(self) -> _Cmd:
        """State, obstacles and planner -> the next setpoint (ENU), with every safety rule."""
        loop = asyncio.get_running_loop()
        c0 = time.perf_counter()
        now = loop.time()
        t = now - (self._t0 or now)
        st = self.link.state()
        age = st.position_age(now)
        pos, vel = self._enu_state(st)
        if self.watchdog.held:
            raise Abort(ExitCode.FAILED, "planning loop stalled: the watchdog switched to Hold")
        if st.flight_mode != "OFFBOARD":  # offboard was confirmed: someone else took over
            near = self._nearest_now(pos)
            self.log.event("takeover", t, mode=st.flight_mode, **near)
            where = (f"; nearest obstacle {near['nearest_id']} at clearance "
                     f"{near['clearance_m']:.2f} m" if near else "")
            raise Abort(ExitCode.FAILED,
                        f"vehicle left offboard (now {st.flight_mode}): mission aborted, "
                        f"vehicle left to the autopilot{where}", touch=False)
        if age > self.cfg.stale_hold:
            raise Abort(ExitCode.FAILED, f"no position for {age:.1f} s (link or telemetry lost)")
        self.table.set_reference(pos)
        answered = self.intake.answered()
        now_unix = time.time()
        self._check_feed(t, now_unix)
        obstacles = self.table.obstacles(now_unix)
        self.clearance.update(t, pos, obstacles, "track")
        if self.virtual is not None:
            truth = self.virtual.at(t)
            self.clearance.update(t, pos, truth, "virtual")
            obstacles = merge(obstacles, truth)
        lim = self.mission.vehicle
        brake = False
        decision = None
        mode = "brake"
        plan_s = 0.0
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise Abort(ExitCode.FAILED, "non-finite vehicle state")
        self.route_monitor.update(t, pos)
        sensed = obstacles.within(pos, lim.sensing_range) if len(obstacles) else obstacles
        if age > self.cfg.stale_brake:
            brake = True
            mode = "brake_stale"
            self._count("telemetry_stale", t, age_ms=round(age * 1e3, 1))
        elif self._feed_degraded(now_unix):
            brake = True
            mode = "brake_tracks_degraded"
            self._count("tracks_degraded", t, kernel_dropped=self.receiver.counters["kernel_dropped"])
        else:
            p0 = time.perf_counter()
            try:
                decision = self.planner.plan(t, pos, vel, sensed)
                v = np.asarray(decision.velocity, dtype=float).reshape(3)
                if not np.all(np.isfinite(v)):
                    raise ValueError(f"non-finite velocity {v}")
                self._planner_failures = 0
            except Exception as exc:
                self._planner_failures += 1
                self._count("planner_error", t, error=f"{exc.__class__.__name__}: {exc}")
                if self._planner_failures >= MAX_PLANNER_FAILURES:
                    raise Abort(ExitCode.FAILED, f"planner keeps failing: {exc}") from None
                decision = None
            plan_s = time.perf_counter() - p0
            if decision is None:
                brake, mode = True, "brake_planner_error"
            elif plan_s > self.period:
                brake, mode = True, "brake_late"
                self._count("late_decision", t, plan_ms=round(plan_s * 1e3, 2))
                self._late_decisions += 1
                if self._late_decisions >= MAX_LATE_DECISIONS:
                    raise Abort(ExitCode.FAILED, f"planner too slow: {self._late_decisions} decisions "
                                f"in a row over the {self.period * 1e3:.0f} ms period "
                                f"(last {plan_s * 1e3:.0f} ms)")
            else:
                mode = decision.mode
                self._late_decisions = 0
        planner_v = (np.asarray(decision.velocity, float).reshape(3)
                     if decision is not None else np.zeros(3))
        if brake:
            cmd = np.zeros(3)
        else:
            cmd = into_box(safety.clamp_speed(planner_v, lim.max_speed), self.envelope)
            if not st.in_air:  # a route starting on the ground: lift off first
                cmd = safety.liftoff(cmd, lim.max_speed)
            # the command goes out at the next slot, one period after the last one (or
            # later if this step is late): `now` is the planning time, up to the planning
            # lead (and an early re-plan for fresh tracks) before that, and measuring from
            # it held the braking to ~65 % of max_accel (docs/planner.md, experiment 1)
            dt = (min(max(now - self._last_send, self.period), 2.0 * self.period)
                  if math.isfinite(self._last_send) else self.period)
            cmd = safety.clamp_accel(cmd, self._last_cmd, dt, lim.max_accel)
        if self.mission.geofence is not None:
            lower, upper = self.mission.geofence
            out = safety.outside_by(pos, lower, upper)
            if out > 1.0:
                raise Abort(ExitCode.FAILED, f"geofence breached by {out:.1f} m")
            cmd = safety.clamp_geofence(cmd, pos, lower, upper, lim.max_accel, vel)
        self._update_lead(time.perf_counter() - c0)
        self._plan_all.append(plan_s)
        return _Cmd(
            t=t, pos=pos, vel=vel, cmd=cmd, planner_v=planner_v, mode=mode,
            threats=int(decision.threats) if decision is not None else 0,
            replanned=bool(decision.replanned) if decision is not None else False,
            obstacles=sensed, known=len(obstacles), plan_s=plan_s, pos_age=age, answered=answered,
            goal=self.arrival.update(t, pos, vel, self._route_flown(decision)),
            brake=brake, flight_mode=st.flight_mode,
        )

    def _route_flown(self, decision: Any) -> bool:
        """The planner flew its route to the end (its final approach, or its goal latch)."""
        if decision is None:
            return False
        return bool(decision.goal_reached or decision.mode == "done"
                    or getattr(self.planner, "route_flown", False))

    def _nearest_now(self, pos: np.ndarray) -> dict[str, Any]:
        """The nearest known obstacle (tracks and virtual) and its clearance now, or {}."""
        t = self._mission_t() or 0.0
        obs = self.table.obstacles(time.time())
        if self.virtual is not None:
            obs = merge(obs, self.virtual.world.at(t))
        if len(obs) == 0:
            return {}
        c = (np.linalg.norm(obs.position - pos, axis=1) - obs.radius
             - self.mission.vehicle.body_radius)
        k = int(np.argmin(c))
        return {"nearest_id": obs.ids[k], "clearance_m": round(float(c[k]), 3)}

    def _feed_degraded(self, now_unix: float) -> bool:
        """The kernel is dropping datagrams (a flood) and the feed's own messages stopped
        coming through: the obstacle picture may be missing something, so brake."""
        last = self.intake.last_ok
        return (
            last is not None
            and now_unix - self.receiver.kernel_drops_at < 0.5
            and now_unix - last > self.cfg.degraded_gap
        )

    def _check_feed(self, t: float, now_unix: float) -> None:
        """The track feed went silent after it was heard: perception lost, end the mission."""
        limit = self.cfg.tracks_timeout
        if limit <= 0:
            return
        last = self.intake.last_ok
        if last is None and self.intake.last_heard is not None and t > limit:
            raise Abort(ExitCode.FAILED, f"no current track in {t:.1f} s of mission: the feed arrives "
                        "but every track is stale or from the future (sender's clock?)")
        if last is None:
            if t > limit and not self._feed_warned:
                self._feed_warned = True
                log.warning("no track feed on udp://%s:%d: flying without obstacle tracks",
                            self.receiver.host, self.receiver.port)
                self.log.event("no_track_feed", t)
            return
        if now_unix - last > limit:
            heard = self.intake.last_heard
            if heard is not None and now_unix - heard <= limit:
                raise Abort(ExitCode.FAILED, f"no current track for {now_unix - last:.1f} s: the feed "
                            "arrives but every track is stale or from the future (sender's clock?)")
            raise Abort(ExitCode.FAILED, f"track feed silent for {now_unix - last:.1f} s: perception lost")

    def _send(self, c: _Cmd, late: float) -> None:
        loop = asyncio.get_running_loop()
        yaw = self._yaw_for(c.cmd, self._last_yaw)
        ned = enu_to_ned(c.cmd)
        try:
            if self.feedforward is None:
                self.link.set_velocity_ned(float(ned[0]), float(ned[1]), float(ned[2]), yaw)
            else:
                dt = loop.time() - self._last_send if math.isfinite(self._last_send) else self.period
                acc = enu_to_ned(self.feedforward(c.cmd, c.vel, min(dt, 2.0 * self.period)))
                self.link.set_velocity_ned(float(ned[0]), float(ned[1]), float(ned[2]), yaw,
                                           accel_ned=(float(acc[0]), float(acc[1]), float(acc[2])))
        except LinkCommandError as exc:
            self._count("setpoint_error", c.t, error=str(exc))
        sent = loop.time()
        sent_unix = time.time()
        self.watchdog.kick()
        self._last_cmd, self._last_send, self._last_yaw = c.cmd, sent, yaw
        self._last_sent = c
        self._send_times.append(sent)
        self._sent_total += 1
        self._cycles += 1
        lat = [sent_unix - a for a in c.answered]
        self._latencies.extend(lat)
        offset = sent_unix - sent  # UNIX minus loop clock, for the arrival phases
        self._arrivals.extend(a - offset for a in c.answered)
        self.log.cycle(
            c.t, c.pos, c.vel, c.cmd, c.mode, c.threats, c.replanned, len(c.obstacles),
            c.plan_s * 1e3, yaw, c.planner_v, c.known, c.pos_age * 1e3, late * 1e3,
            max(lat) * 1e3 if lat else math.nan, sent_unix, c.flight_mode,
        )
        ob = c.obstacles
        if len(ob):
            self.log.obstacles(c.t, ob.ids, ob.position, ob.radius, ob.velocity, ob.covariance)
        self.scene.on_cycle(sent_unix, c.t, c.pos, c.vel, c.cmd, ob, self.planner, c.mode)  # viz
        self.log.flush()
        if self.virtual is not None:
            self.virtual.flush()

    def _count(self, name: str, t: float, **fields: Any) -> None:
        self._events[name] += 1
        n = self._events[name]
        if n <= 3 or n % 100 == 0:
            self.log.event(name, t, count=n, **fields)

    def _log_counters(self, t: float) -> None:
        now = time.monotonic()
        if now - self._last_counter_log < 1.0:
            return
        self._last_counter_log = now
        counters = dict(self.receiver.counters)
        if counters != self._last_counters:
            self._last_counters = counters
            self.log.event("track_counters", t, **counters)

    # ---- the end ----------------------------------------------------------------
    async def _finish(self, touch: bool) -> None:
        """Leave the vehicle safe: offboard off, then land (and disarm) or hold."""
        self._phase = "finish"
        st = self.link.state()
        if not touch:
            self.log.event("vehicle_left_as_is", self._mission_t(), mode=st.flight_mode)
            return
        if not self._arm_attempted:
            return  # nothing was commanded
        await self._wait_link(self.cfg.link_wait)
        st = self.link.state()
        if self._offboard or (self._offboard_attempted and st.flight_mode == "OFFBOARD"):
            try:
                await self._finish_call(self.link.stop_offboard(), 5.0)
                self.log.event("offboard_stopped", self._mission_t())
            except (LinkError, asyncio.TimeoutError) as exc:
                self.log.event("offboard_stop_failed", self._mission_t(), error=str(exc))
                with contextlib.suppress(LinkError, asyncio.TimeoutError):
                    await self._finish_call(self.link.hold(), 5.0)
            self._offboard = False
        st = self.link.state()
        if not (self._armed_by_us or st.armed):  # an unacknowledged arm may still have armed it
            return
        if not st.in_air:
            if st.armed:
                with contextlib.suppress(LinkError, asyncio.TimeoutError):
                    await self._finish_call(self.link.disarm(), 5.0)
                    self.log.event("disarmed", self._mission_t())
            return
        if self.cfg.on_exit == "hold":
            if st.flight_mode not in ("HOLD",):
                with contextlib.suppress(LinkError, asyncio.TimeoutError):
                    await self._finish_call(self.link.hold(), 5.0)
            self.log.event("holding", self._mission_t())
            return
        try:
            await self._finish_call(self.link.land(), 5.0)
        except (LinkError, asyncio.TimeoutError) as exc:
            self.log.event("land_failed", self._mission_t(), error=str(exc))
            return
        self.log.event("landing", self._mission_t())
        pos, _ = self._enu_state(st)
        timeout = self.cfg.land_timeout or (max(pos[2], 0.0) / 0.5 + 20.0)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline and not self._force:
            st = self.link.state()
            if not st.in_air:
                break
            await asyncio.sleep(0.1)
        else:
            self.log.event("landing_not_confirmed", self._mission_t(), forced=self._force)
            return
        self.log.event("landed", self._mission_t())
        await asyncio.sleep(0.3)
        if self.link.state().armed:
            with contextlib.suppress(LinkError, asyncio.TimeoutError):
                await self._finish_call(self.link.disarm(), 5.0)
        self.log.event("disarmed", self._mission_t(), armed=self.link.state().armed)

    async def _wait_link(self, timeout: float) -> None:
        """Wait (bounded) for fresh telemetry, so the ending commands can reach the vehicle."""
        loop = asyncio.get_running_loop()
        st = self.link.state()
        if st.connected and st.position_age(loop.time()) < 0.5:
            return
        self.log.event("waiting_for_link", self._mission_t(), timeout_s=timeout)
        deadline = loop.time() + timeout
        while loop.time() < deadline and not self._force:
            st = self.link.state()
            if st.connected and st.position_age(loop.time()) < 0.5:
                self.log.event("link_back", self._mission_t())
                return
            await asyncio.sleep(0.1)
        self.log.event("link_not_back", self._mission_t())

    async def _finish_call(self, coro: Any, timeout: float) -> Any:
        return await asyncio.wait_for(coro, timeout)

    def _summary(self, code: ExitCode, reason: str) -> dict[str, Any]:
        sends = np.fromiter(self._send_times, float)
        intervals = np.diff(sends) if sends.size > 1 else np.zeros(0)
        out: dict[str, Any] = {
            "mission": self.mission.name,
            "log_dir": str(self.log.dir),
            "exit_code": int(code),
            "outcome": code.name.lower(),
            "reason": reason,
            "goal_reached": self._goal,
            "mission_time_s": round(self._mission_t() or 0.0, 3),
            "setpoints": self._sent_total,
            "rate_hz_asked": self.cfg.rate_hz,
            "rate_hz": round(float((sends.size - 1) / (sends[-1] - sends[0])), 3) if sends.size > 2 else None,
            "interval": stats_ms(intervals),
            "interval_jitter": stats_ms(np.abs(intervals - self.period)),
            "pulled_setpoints": self._pulled,
            "grid_shift_ms": round(self._shifted * 1e3, 3),
            "late_slots": self._late,
            "decision": stats_ms(np.fromiter(self._plan_all, float)),
            "track_to_setpoint": stats_ms(np.fromiter(self._latencies, float)),
            "tracks": dict(self.receiver.counters),
            "tracks_log_suppressed": self.log.tracks_suppressed,
            "events": dict(self._events),
            "watchdog_brakes": self.watchdog.brakes,
            "watchdog_hold": self.watchdog.held,
            "goal_rule": self.arrival.how,
            "virtual_obstacles": 0 if self.virtual is None else len(self.virtual),
            "waypoints": self.route_monitor.records(),
        }
        out.update(self.clearance.summary())
        return out
