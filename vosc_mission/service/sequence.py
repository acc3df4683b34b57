"""The flight sequence around the mission: connect, read PX4's limits, arm, take off,
start offboard; and at the end leave the vehicle safe (offboard off, land or hold).

`FlightSequence` is mixed into service.runner.FlightService (its state lives there)."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
from typing import Any

import numpy as np

from vosc_mission.envelope import PX4_LIMIT_PARAMS, Envelope, fit_mission, unflyable
from vosc_mission.preflight import MIN_CRUISE
from vosc_mission.service.config import ExitCode
from vosc_mission.service.outcome import Abort
from vosc_mission.vehicle.link import (
    ArmDenied,
    ConnectTimeout,
    LinkCommandError,
    LinkError,
    NoPosition,
    OffboardDenied,
    TakeoffFailed,
)

log = logging.getLogger("vosc_mission.service.runner")

# s to wait for the vehicle to report OFFBOARD after offboard start was acknowledged: PX4
# SITL shows it 0.65-1.0 s later (measured), MAVSDK gives up streaming after 3 s
OFFBOARD_CONFIRM_S = 3.0


class FlightSequence:
    """Connect, arm, take off, start offboard (before the setpoint loop) and finish."""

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
        self.limits = self._step_limits()  # every setpoint inside PX4's box from now on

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
        # the kernels are ready before the vehicle leaves the ground: a vehicle hovering in
        # PX4's Hold while they compile (~40 s here, minutes on a Pi) avoids nothing
        await self._planner_ready()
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

    async def _planner_ready(self) -> None:
        """The first flight on a machine compiles the planner's kernels in a child process
        (`kernel_build`, a kernel_cache.KernelBuild, set by the caller) while it connects:
        wait for it here, on the ground before arming, then load the kernels, so that no
        decision in the air compiles and nothing hovers unprotected meanwhile."""
        build = getattr(self, "kernel_build", None)
        if build is None:
            return
        loop = asyncio.get_running_loop()
        t_wait = loop.time()
        if not build.done():
            log.warning("waiting for the planner's kernels (compiling for %.0f s so far); "
                        "the vehicle arms once they are loaded", build.seconds())
        while not build.done():
            self.table.set_reference(self._enu_state(self.link.state())[0])
            self.intake.process(0.005)
            self.intake.answered()
            await self._guard(asyncio.sleep(0.05))
        failure = build.failure()
        if failure:  # what is missing compiles here, still before offboard
            log.warning("the background compile of the planner's kernels failed (%s): "
                        "compiling them here before offboard", failure)
        await self._guard(build.load())
        self.log.event("planner_ready", None, compile_s=round(build.seconds(), 3),
                       waited_s=round(loop.time() - t_wait, 3), failure=failure or None)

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
        self._phase = "landing"  # the status line shows the altitude, no more the goal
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

