"""Fakes shared by the tests: a scripted vehicle link (`FakeLink`, a point-mass plant
behind the VehicleLink contract), a planner that flies straight to the goal
(`GoalPlanner`), a small mission (`MISSION_YAML`) and `fly`, one whole service flight
with them."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import numpy as np

from vosc_mission.core.plant import point_mass_step
from vosc_mission.core.types import PlanDecision
from vosc_mission.mission import load_mission
from vosc_mission.service.config import ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService
from vosc_mission.vehicle.link import ArmDenied, ConnectTimeout, OffboardDenied, VehicleState

MISSION_YAML = """\
name: loop-unit
frame: local_enu
vehicle: {max_speed: 3.0, max_accel: 3.0, body_radius: 0.3, sensing_range: 10.0}
route:
  - [0, 0, 1]
  - [4, 0, 1]
"""


class FakeLink:
    """A VehicleLink with a point-mass vehicle, fault switches and a record of commands."""

    def __init__(self, *, refuse_arm=False, refuse_offboard=False, start_armed=False,
                 connect_ok=True) -> None:
        self.pos = np.zeros(3)  # NED
        self.vel = np.zeros(3)
        self.cmd = np.zeros(3)
        self.armed = start_armed
        self.in_air = start_armed
        self.mode = "HOLD"
        self.refuse_arm, self.refuse_offboard, self.connect_ok = refuse_arm, refuse_offboard, connect_ok
        self.frozen_until = -math.inf
        self.pos_time = -math.inf
        self.takeoff_target = 0.0
        self.commands: list[str] = []
        self.setpoints: list[tuple[float, np.ndarray]] = []
        self.thread_brakes = 0
        self.thread_holds = 0
        self._task: asyncio.Task | None = None
        self._scripts: list = []  # coroutine functions run once offboard starts
        self._script_tasks: list[asyncio.Task] = []

    def after_offboard(self, script) -> None:
        """Run the coroutine function `script()` in the flight's event loop once the
        vehicle is in offboard (a test's fault or event, scripted on the mission clock)."""
        self._scripts.append(script)

    async def _run_after_offboard(self, script) -> None:
        await self.in_offboard.wait()
        await script()

    async def connect(self, url: str, timeout_s: float) -> None:
        if not self.connect_ok:
            raise ConnectTimeout(f"no autopilot heard on {url} within {timeout_s:g} s")
        self.in_offboard = asyncio.Event()
        loop = asyncio.get_running_loop()
        self._task = loop.create_task(self._physics())
        self._script_tasks = [loop.create_task(self._run_after_offboard(f)) for f in self._scripts]

    async def _physics(self) -> None:
        dt = 0.01
        while True:
            await asyncio.sleep(dt)
            target = self.cmd if self.mode == "OFFBOARD" else np.zeros(3)
            if self.mode == "TAKEOFF":
                target = np.array([0.0, 0.0, -1.5])
                if self.pos[2] <= self.takeoff_target:
                    self.mode = "HOLD"
            if self.mode == "LAND":
                target = np.array([0.0, 0.0, 1.0])
            self.pos, self.vel, _ = point_mass_step(self.pos, self.vel, target, dt, 3.0, lag=0.05)
            if self.pos[2] < 0.0:
                self.in_air = True
            if self.mode == "LAND" and self.pos[2] >= -0.01:
                self.pos[2], self.vel[:] = 0.0, 0.0
                self.in_air, self.armed = False, False
            now = time.monotonic()
            if now >= self.frozen_until:
                self.pos_time = now

    def set_mode_listener(self, callback) -> None:
        self.mode_listener = callback

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        await asyncio.sleep(0.05)
        return self.state()

    def state(self) -> VehicleState:
        return VehicleState(self.pos.copy(), self.vel.copy(), self.pos_time, self.armed,
                            self.in_air, self.mode, True, True, True)

    async def arm(self) -> None:
        self.commands.append("arm")
        if self.refuse_arm:
            raise ArmDenied("arm", "COMMAND_DENIED")
        self.armed = True

    async def disarm(self) -> None:
        self.commands.append("disarm")
        self.armed = False

    async def takeoff(self, altitude_m: float) -> None:
        self.commands.append("takeoff")
        self.takeoff_target = -altitude_m
        self.mode = "TAKEOFF"

    async def land(self) -> None:
        self.commands.append("land")
        self.mode = "LAND"

    async def hold(self) -> None:
        self.commands.append("hold")
        self.mode = "HOLD"

    def set_velocity_ned(self, north: float, east: float, down: float, yaw_deg: float,
                         accel_ned: tuple[float, float, float] | None = None) -> None:
        self.cmd = np.array([north, east, down])
        self.setpoints.append((time.monotonic(), self.cmd.copy()))

    offboard_shows_after = 0.0  # s: PX4 reports OFFBOARD this long after the ack (SITL: ~1 s)

    async def start_offboard(self) -> None:
        self.commands.append("offboard_start")
        if self.refuse_offboard:
            raise OffboardDenied("offboard start", "COMMAND_DENIED")
        if self.offboard_shows_after > 0.0:
            asyncio.get_running_loop().call_later(self.offboard_shows_after, self._show_offboard)
        else:
            self._show_offboard()

    def _show_offboard(self) -> None:
        self.mode = "OFFBOARD"
        self.in_offboard.set()

    async def stop_offboard(self) -> None:
        self.commands.append("offboard_stop")
        self.mode = "HOLD"

    def emergency_brake(self) -> None:
        self.thread_brakes += 1
        self.cmd = np.zeros(3)

    def emergency_hold(self) -> None:
        self.thread_holds += 1
        self.mode = "HOLD"

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        for task in self._script_tasks:  # scripts that outlive the flight (endless senders)
            task.cancel()


class GoalPlanner:
    """Flies straight to the goal at `speed`; optional faults by mission time."""

    name = "goal"

    def __init__(self, goal, speed=3.0, hang_at=None, raise_always=False, velocity=None,
                 compute_s=0.0):
        self.compute_s = compute_s  # s each plan() takes (the loop then plans that early)
        self.goal = np.asarray(goal, float)
        self.speed = speed
        self.hang_at = hang_at
        self.raise_always = raise_always
        self.velocity = velocity
        self.calls = 0

    def plan(self, t, position, velocity, obstacles):
        self.calls += 1
        if self.raise_always:
            raise RuntimeError("planner bug")
        if self.hang_at is not None and t > self.hang_at:
            self.hang_at = None
            time.sleep(1.5)  # a synchronous hang: the event loop is stuck
        if self.compute_s:
            time.sleep(self.compute_s)
        if self.velocity is not None:
            return PlanDecision(np.asarray(self.velocity, float))
        d = self.goal - position
        n = float(np.linalg.norm(d))
        if n < 0.4:
            return PlanDecision(np.zeros(3), mode="done", goal_reached=True)
        return PlanDecision(d / n * min(self.speed, 2.0 * n))


def fly(tmp_path: Path, link: FakeLink, planner, mission_text: str = MISSION_YAML, **cfg) -> tuple:
    mpath = tmp_path / "m.yaml"
    mpath.write_text(mission_text)
    mission = load_mission(mpath)
    receiver = TrackReceiver("127.0.0.1", 0)
    receiver.bind()
    log_dir = tmp_path / "log"
    virtual = cfg.pop("virtual", None)
    config = ServiceConfig(connect_url="udpout://127.0.0.1:1", log_dir=log_dir,
                           on_exit=cfg.pop("on_exit", "hold"), **cfg)

    async def main():
        service = FlightService(mission, config, link, receiver, planner, FlightLog(log_dir),
                                virtual=None if virtual is None else virtual(log_dir))
        try:
            return await service.run()
        finally:
            await link.close()

    result = asyncio.run(main())
    events = [line for line in (log_dir / "events.jsonl").read_text().splitlines()]
    return result, events
