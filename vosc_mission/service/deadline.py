"""The setpoint loop on absolute deadlines: sleep until the planning moment taking track
datagrams in as they come, compute the setpoint (service.step), send it in its slot, keep
the slot grid just after a periodic feed's arrivals (service.timing).

A datagram that brings new tracks between two slots is answered at once by one extra
setpoint (a "track" setpoint, through the same compute_setpoint as every slot): at most
one per period and never closer than TRIGGER_GAP_S to another send, so the vehicle gets at
most 2 x rate setpoints a second and the slot grid keeps its timing; tracks too close to
the next slot are answered by that slot, sent up to `pull` early. No busy-wait: a send
goes out when the event loop wakes for it (epoll's 1 ms timeout grain makes that 0-1 ms
after its time, the same for every slot, so it costs no interval jitter).

`DeadlineLoop` is mixed into service.runner.FlightService (its state lives there)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vosc_mission.core.frames import cov_ned_to_enu, enu_to_ned, yaw_ned_deg_from_enu_velocity
from vosc_mission.core.rangefloor import height_offset
from vosc_mission.core.types import Obstacles
from vosc_mission.mission import Mission
from vosc_mission.service import safety
from vosc_mission.service.config import ExitCode
from vosc_mission.service.outcome import Abort
from vosc_mission.service.step import PlanOutcome, Setpoint, compute_setpoint, plan_once
from vosc_mission.service.timing import (
    PHASE_EVERY,
    PHASE_MIN_SAMPLES,
    PHASE_STEP_S,
    PHASE_WINDOW_S,
    phase_shift,
)
from vosc_mission.service.virtual import merge
from vosc_mission.vehicle.link import LinkCommandError, VehicleState

TRIGGER_GAP_S = 0.002  # s, a track setpoint keeps at least this far from any other send


@dataclass
class _Cmd:
    """One setpoint about to be sent (ENU) with what produced it."""

    t: float
    pos: np.ndarray
    vel: np.ndarray
    setpoint: Setpoint
    threats: int
    replanned: bool
    obstacles: Obstacles  # the ones in sensing range, handed to the planner
    known: int  # obstacles known at all (tracks and virtual), in range or not
    pos_age: float
    answered: list[float]
    goal: bool
    flight_mode: str
    by_track: bool = False  # an extra setpoint between slots, answering new tracks


def percentile95(values: Any) -> float:
    """The 95th percentile of a few numbers, linear between the closest ranks
    (np.percentile's default), without numpy's overhead on a short deque."""
    a = sorted(values)
    at = 0.95 * (len(a) - 1)
    lo = int(at)
    hi = min(lo + 1, len(a) - 1)
    return a[lo] + (a[hi] - a[lo]) * (at - lo)


def default_mission_timeout(mission: Mission) -> float:
    """s of mission time allowed: twice the route at cruise speed plus 30 s."""
    length = float(np.sum(np.linalg.norm(np.diff(mission.route, axis=0), axis=1)))
    speed = mission.planner.cruise_speed or mission.vehicle.max_speed
    return 2.0 * length / max(speed, 0.1) + 30.0


class DeadlineLoop:
    """The mission's setpoint loop (see the module doc)."""

    # called with the loop time (s) right after each setpoint went out, e.g. the fleet's
    # state publication (service/share.py); must be quick
    after_send: Callable[[float], None] | None = None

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


    # ---- the setpoint loop ------------------------------------------------------
    async def _fly(self) -> None:
        """The setpoint loop: one send per slot, in [slot - pull, slot], and at most one
        track setpoint between two slots; see the module doc."""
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
            # Until the planning moment: take tracks in as they come. New tracks get a
            # track setpoint at once where one is allowed, else they move the slot's send
            # to the earliest allowed time of this slot.
            while True:
                if self._stop.is_set():
                    raise Abort(ExitCode.INTERRUPTED, "stopped by signal")
                trigger = self._trigger_at(loop.time(), earliest) if intake.has_unanswered() else None
                if trigger is not None and trigger <= loop.time():
                    cmd = self._compute(loop.time(), by_track=True)
                    self._send(cmd, math.nan)
                    if self._done(cmd, timeout):
                        return
                    continue
                if trigger is not None:
                    wake = trigger
                else:
                    wake = (earliest if intake.has_unanswered() else deadline) - self._lead()
                if not await self._sleep_until(wake, wake_on_tracks=True):
                    if trigger is not None:
                        continue  # its time has come: send it
                    break
                intake.process(budget)
            intake.process(budget)
            gap = self._last_send + TRIGGER_GAP_S  # a late track setpoint keeps its distance
            target = max(earliest if intake.has_unanswered() else deadline, gap)
            cmd = self._compute(target)
            # Until the send time: tracks arriving now get a fresh plan if there is time.
            while loop.time() < target:
                if not await self._sleep_until(target, wake_on_tracks=True):
                    break
                intake.process(budget)
                if intake.has_unanswered() and loop.time() + self._lead() <= deadline:
                    target = max(earliest, loop.time(), gap)
                    cmd = self._compute(target)
            if self._stop.is_set():  # woken by the signal before the send time
                raise Abort(ExitCode.INTERRUPTED, "stopped by signal")
            late = loop.time() - deadline
            if target < deadline:
                self._pulled += 1
            self._send(cmd, late)
            if self._done(cmd, timeout):
                return
            deadline += T
            if self._slots % PHASE_EVERY == 0:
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

    def _trigger_at(self, now: float, earliest: float) -> float | None:
        """Loop time (s) for a track setpoint answering the waiting tracks, or None when
        the next slot answers them: one track setpoint per period at most, TRIGGER_GAP_S
        from the last send and (with the planning lead) from the slot's earliest send."""
        if self._last_send > self._last_slot_send:  # this period had its track setpoint
            return None
        at = max(now, self._last_send + TRIGGER_GAP_S)
        if earliest - at < TRIGGER_GAP_S + self._lead():
            return None
        return at

    def _done(self, cmd: _Cmd, timeout: float) -> bool:
        """After a send: True when the goal is reached (logged); Abort past the timeout."""
        if cmd.goal:
            self._goal = True
            self.log.event("goal_reached", cmd.t, position=np.round(cmd.pos, 3),
                           rule=self.arrival.how,
                           distance_m=round(float(np.linalg.norm(self.mission.goal - cmd.pos)), 3))
            return True
        if cmd.t > timeout:
            raise Abort(ExitCode.FAILED, f"goal not reached within {timeout:.0f} s of mission time")
        self._log_counters(cmd.t)
        return False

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
            p95 = percentile95(self._plan_times)
            self._lead_s = min(max(p95 + 0.0005, 0.001), 0.008)

    def _yaw_for(self, v_enu: np.ndarray, fallback: float) -> float:
        yaw = self.mission.yaw
        if isinstance(yaw, str):
            return yaw_ned_deg_from_enu_velocity(v_enu, fallback)
        return safety.yaw_from_heading(float(yaw))

    def _compute(self, send_at: float | None = None, by_track: bool = False) -> _Cmd:
        """State, obstacles and planner -> the next setpoint (ENU), with every safety rule,
        for a send at loop time `send_at` (s); by_track: a track setpoint, sent at once."""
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
        if self._coast is not None:  # perception lost: the last picture, predicted
            obstacles = self._coasting(t, now_unix, pos)
        elif len(obstacles):
            self._picture = (now_unix, obstacles)
        self.clearance.update(t, pos, obstacles, "track")
        if self.virtual is not None:
            truth = self.virtual.at(t)
            self.clearance.update(t, pos, truth, "virtual")
            obstacles = merge(obstacles, truth)
        lim = self.mission.vehicle
        if not all(map(math.isfinite, (*pos, *vel))):
            raise Abort(ExitCode.FAILED, "non-finite vehicle state")
        self.route_monitor.update(t, pos)
        sensed = obstacles
        if len(obstacles):  # Obstacles.within, without the copy when every one is in range
            inside = np.linalg.norm(obstacles.position - pos, axis=1) <= lim.sensing_range
            if not inside.all():
                sensed = obstacles.select(inside)
        sensed = sensed.with_own_covariance(self._own_covariance(t, st))
        brake = None
        if age > self.cfg.stale_brake:
            brake = "brake_stale"
            self._count("telemetry_stale", t, age_ms=round(age * 1e3, 1))
        elif self._feed_degraded(now_unix):
            brake = "brake_tracks_degraded"
            self._count("tracks_degraded", t, kernel_dropped=self.receiver.counters["kernel_dropped"])
        outcome = (None if brake is not None
                   else plan_once(self.planner, t, pos, vel, sensed, time.perf_counter))
        sp = self._step(t, pos, vel, st.in_air, outcome, now, send_at, brake, by_track,
                        fence_position=self._range_position(t, pos, st, now))
        self._update_lead(time.perf_counter() - c0)
        self._plan_all.append(sp.plan_s)
        decision = sp.decision
        arrived = self.arrival.update(t, pos, vel, self._route_flown(decision))
        if arrived:  # a settled hover arrives wider than the goal's radius: passed then
            self.route_monitor.arrive(t)
        return _Cmd(
            t=t, pos=pos, vel=vel, setpoint=sp,
            threats=int(decision.threats) if decision is not None else 0,
            replanned=bool(decision.replanned) if decision is not None else False,
            obstacles=sensed, known=len(obstacles), pos_age=age, answered=answered,
            goal=arrived,
            flight_mode=st.flight_mode, by_track=by_track,
        )

    def _range_position(self, t: float, pos: np.ndarray, st: VehicleState,
                        now: float) -> np.ndarray:
        """The position (ENU m) the geofence's floor and ceiling are kept by: the estimate
        with its height replaced by a current downward range reading's (core/rangefloor)."""
        dz = height_offset(st.range_down, now, self.range_params)
        if dz is None:
            return pos
        if self._range_offsets is None:
            self._range_offsets = [dz, dz]
            self.log.event("range_height", t, offset_m=round(dz, 3))
        self._range_offsets = [min(self._range_offsets[0], dz), max(self._range_offsets[1], dz)]
        return pos + np.array([0.0, 0.0, dz])

    def _own_covariance(self, t: float, st: VehicleState) -> np.ndarray | None:
        """The vehicle's own position covariance (ENU, m^2) to add to the tracks', or None
        (not reported by the autopilot, or `planner.avoid.own_uncertainty` off)."""
        cov = st.position_covariance_ned
        if cov is None or not self.mission.planner.avoid.own_uncertainty:
            return None
        cov = cov_ned_to_enu(cov)
        if not self._own_cov_seen:
            self._own_cov_seen = True
            sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
            self.log.event("own_covariance", t, sigma_east_m=round(float(sd[0]), 3),
                           sigma_north_m=round(float(sd[1]), 3),
                           sigma_up_m=round(float(sd[2]), 3))
        return cov

    def _step(self, t: float, pos: np.ndarray, vel: np.ndarray, in_air: bool,
              outcome: PlanOutcome | None, now: float, send_at: float | None = None,
              brake: str | None = None, by_track: bool = False,
              fence_position: np.ndarray | None = None) -> Setpoint:
        """The setpoint step (service.step.compute_setpoint) with this flight's state and
        limits, at loop time `now` (s) for a send at `send_at` (s; None: now); counts its
        events, raises Abort when it says the mission cannot go on.

        The command goes out at the next slot, one period after the last one (or later if
        this step is late): `now` is the planning time, up to the planning lead (and an
        early re-plan for fresh tracks) before that, and measuring the acceleration limit
        from it held the braking to ~65 % of max_accel (docs/planner.md, experiment 1).
        Where a track setpoint is this one or the last one, the interval between the two
        sends is shorter than a period and the limit is measured on it (at least
        TRIGGER_GAP_S), so the command changes no faster than max_accel over any interval."""
        T, last = self.period, self._last_send
        if math.isfinite(last):
            at = now if send_at is None else send_at
            prev = self._last_sent
            if by_track or (prev is not None and prev.by_track):
                dt = min(max(at - last, TRIGGER_GAP_S), 2.0 * T)
            else:
                dt = min(max(now - last, T), 2.0 * T)
            send_dt = min(at - last, 2.0 * T)
        else:
            dt = send_dt = T
        sp = compute_setpoint(self._step_state, self.limits, position=pos, velocity=vel,
                              in_air=in_air, outcome=outcome, dt=dt, send_dt=send_dt,
                              brake=brake, fence_position=fence_position)
        for name, fields in sp.events:
            self._count(name, t, **fields)
        if sp.fatal is not None:
            raise Abort(ExitCode.FAILED, sp.fatal)
        return sp

    def _route_flown(self, decision: Any) -> bool:
        """The planner flew its route to the end (its final approach, or its goal latch)."""
        if decision is None:
            return False
        return bool(decision.goal_reached or decision.mode == "done"
                    or getattr(self.planner, "route_flown", False))


    def _send(self, c: _Cmd, late: float) -> None:
        loop = asyncio.get_running_loop()
        sp = c.setpoint
        yaw = self._yaw_for(sp.command, self._last_yaw)
        ned = enu_to_ned(sp.command)
        try:
            if sp.acceleration is None:
                self.link.set_velocity_ned(float(ned[0]), float(ned[1]), float(ned[2]), yaw)
            else:
                acc = enu_to_ned(sp.acceleration)
                self.link.set_velocity_ned(float(ned[0]), float(ned[1]), float(ned[2]), yaw,
                                           accel_ned=(float(acc[0]), float(acc[1]), float(acc[2])))
        except LinkCommandError as exc:
            self._count("setpoint_error", c.t, error=str(exc))
        sent = loop.time()
        sent_unix = time.time()
        self.watchdog.kick()
        self._step_state, self._last_send, self._last_yaw = sp.state, sent, yaw
        self._last_sent = c
        if c.by_track:
            self._track_sends += 1
        else:
            self._send_times.append(sent)
            self._last_slot_send = sent
            self._slots += 1
        self._sent_total += 1
        self._cycles += 1
        lat = [sent_unix - a for a in c.answered]
        self._latencies.extend(lat)
        offset = sent_unix - sent  # UNIX minus loop clock, for the arrival phases
        self._arrivals.extend(a - offset for a in c.answered)
        self.log.cycle(
            c.t, c.pos, c.vel, sp.command, sp.mode, c.threats, c.replanned, len(c.obstacles),
            sp.plan_s * 1e3, yaw, sp.planner_velocity, c.known, c.pos_age * 1e3, late * 1e3,
            max(lat) * 1e3 if lat else math.nan, sent_unix, c.flight_mode, c.by_track,
        )
        ob = c.obstacles
        if len(ob):
            self.log.obstacles(c.t, ob.ids, ob.position, ob.radius, ob.velocity, ob.covariance)
        self.scene.on_cycle(sent_unix, c.t, c.pos, c.vel, sp.command, ob, self.planner,
                            sp.mode)  # viz
        if self.log.maybe_flush() and self.virtual is not None:  # every FLUSH_S
            self.virtual.flush()
        if self.after_send is not None:
            self.after_send(sent)

