"""Fakes shared by the tests: a scripted vehicle link (`FakeLink`, a point-mass plant
behind the VehicleLink contract), a planner that flies straight to the goal
(`GoalPlanner`), a small mission (`MISSION_YAML`) and `fly`, one whole service flight
with them; for the mock vehicle's tests `mock` (a mock process, with `connect` for
MAVSDK) and `Gcs`, a pymavlink ground station."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from pymavlink.dialects.v20 import common as mavlink

from vosc_mission.core.plant import point_mass_step
from vosc_mission.core.types import PlanDecision
from vosc_mission.mission import load_mission
from vosc_mission.service.config import ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService
from vosc_mission.vehicle.link import ArmDenied, ConnectTimeout, OffboardDenied, VehicleState
from vosc_mission.vehicle.mock.process import start_mock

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
        self.pos_cov: np.ndarray | None = None  # (3, 3) NED m^2, as PX4's ODOMETRY gives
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
                            self.in_air, self.mode, True, True, True, self.pos_cov)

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
    _, port = receiver.bind()
    sender = cfg.pop("sender", None)  # async sender(port): a track feed, once offboard starts
    if sender is not None:
        link.after_offboard(lambda: sender(port))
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


# protocol tests: no spool-up, ideal tracking, the reported position is the truth
FAST = {"health_delay": 0.0, "plant": "ideal", "estimate_drift": "none"}


def process_gone(pid: int) -> bool:
    """Whether process pid has exited (a zombie counts as exited)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie still answers kill(0); look at its state.
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] == "Z"
    except FileNotFoundError:
        return True


@contextmanager
def mock(**options):
    with start_mock(**{**FAST, **options}) as handle:
        yield handle
    assert process_gone(handle.pid), f"mock pid {handle.pid} still running"


async def connect(port: int, timeout: float = 5.0) -> tuple[Mavsdk, object, float]:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    t0 = time.monotonic()
    await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
    system = await sdk.first_autopilot(timeout_s=timeout)
    assert system is not None, "MAVSDK found no autopilot"
    return sdk, system, time.monotonic() - t0


async def until(agen, predicate, timeout: float):
    async def first():
        async for item in agen:
            if predicate(item):
                return item

    return await asyncio.wait_for(first(), timeout)


async def poll(getter, predicate, timeout: float, period: float = 0.005):
    """Poll a MAVSDK getter (its cached value) until predicate holds; returns the value."""
    deadline = time.monotonic() + timeout
    while True:
        value = await getter()
        if predicate(value):
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{getter.__name__}: still {value!r} after {timeout} s")
        await asyncio.sleep(period)


class Gcs:
    """A minimal second ground station on pymavlink (sysid 250)."""

    def __init__(self, port: int) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink.MAVLink(None, 250, 190)
        self.mav.robust_parsing = True

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def hello(self) -> None:
        self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def recv(self, timeout: float):
        """Messages (with receipt times) until `timeout` s pass without any."""
        self.sock.settimeout(timeout)
        try:
            data, _ = self.sock.recvfrom(65_535)
        except socket.timeout:
            return []
        now = time.monotonic()
        return [(now, m) for m in (self.mav.parse_buffer(data) or [])]

    def wait(self, kind: str, timeout: float = 3.0, pred=lambda m: True):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, m in self.recv(0.2):
                if m.get_type() == kind and pred(m):
                    return t, m
        raise AssertionError(f"no {kind} within {timeout} s")

    def collect(self, seconds: float) -> list:
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            out += self.recv(max(deadline - time.monotonic(), 0.01))
        return out

    def command(self, cmd: int, *params: float, timeout: float = 2.0):
        p = list(params) + [math.nan] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        return self.wait("COMMAND_ACK", timeout, lambda m: m.command == cmd)[1]

    def setpoint_velocity(self, n: float, e: float, d: float) -> None:
        self.send(self.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x09C7, 0, 0, 0, n, e, d, 0, 0, 0, 0, 0))

    def close(self) -> None:
        self.sock.close()
