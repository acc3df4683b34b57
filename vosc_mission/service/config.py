"""Options of the fly-mission service and its exit codes (documented in docs/service.md)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path


class ExitCode(IntEnum):
    """Process exit codes of `vosc fly-mission`. The vehicle is left safe in every case."""

    OK = 0  # goal reached, then held or landed as asked
    BUG = 1  # an unexpected error (a traceback is in the log)
    BAD_INPUT = 2  # unreadable mission, bad option or URL
    FAILED = 3  # flew but did not finish: failsafe, vehicle left offboard, time-out
    CONNECT_TIMEOUT = 4  # no autopilot heard on --connect within the timeout
    NO_POSITION = 5  # no local position / not armable within the timeout
    ARM_DENIED = 6  # the vehicle refused to arm
    TAKEOFF_FAILED = 7  # takeoff refused or the climb did not finish
    OFFBOARD_DENIED = 8  # the vehicle refused offboard mode
    ALREADY_ARMED = 9  # found the vehicle armed at start: not taking control (restart safety)
    INTERRUPTED = 10  # SIGINT / SIGTERM: offboard stopped, then held or landed
    UNFLYABLE = 11  # PX4's speed limits leave the route unflyable: not armed, nothing commanded


DEFAULT_TRACKS_URL = "udp://127.0.0.1:14640"


@dataclass(frozen=True)
class ServiceConfig:
    """Everything the service needs besides the mission. Units: s, Hz, ms where named."""

    connect_url: str
    log_dir: Path
    tracks_host: str = "127.0.0.1"
    tracks_port: int = 14640
    rate_hz: float = 50.0  # setpoint rate
    on_exit: str = "land"  # land | hold
    connect_timeout: float = 10.0  # s
    ready_timeout: float = 30.0  # s, local position + armable
    takeoff_timeout: float | None = None  # s, None = from the altitude
    mission_timeout: float | None = None  # s of mission time, None = from the route
    land_timeout: float | None = None  # s, None = from the altitude
    pull_ms: float = 2.0  # ms, how much earlier than its slot a setpoint may go out
    stale_brake: float = 0.25  # s without position -> zero velocity
    stale_hold: float = 1.5  # s without position -> Hold, mission aborted
    link_wait: float = 10.0  # s the safe ending waits for a lost link/telemetry to return
    stall_brake: float = 0.1  # s without a setpoint from the loop -> watchdog brakes
    stall_hold: float = 1.0  # s without a setpoint from the loop -> watchdog Hold
    tracks_timeout: float = 1.0  # s without any valid track message (heartbeats count) once
    #                              the feed was heard -> mission ended (Hold); 0 = no check
    degraded_gap: float = 0.2  # s without a valid message while the kernel drops -> brake
    track_max_age: float = 1.0  # s, tracks older than this are dropped (and aged out)
    track_max_future: float = 0.25  # s, stamps further ahead of our clock are dropped
    track_capacity: int = 64  # tracks held at most
    track_queue: int = 256  # datagrams waiting at most (oldest dropped beyond): bounds the delay
    intake_budget_ms: float = 3.0  # ms of track decoding per wake-up at most
    planner: str = "vosc"
    ground_takeoff_m: float = 1.5  # m, PX4 takes off at least this high before offboard starts
    accel_feedforward: bool = True  # send acceleration feed-forward with velocity (core/feedforward.py)
    goal_settle_radius: float = 1.0  # m, a settled hover this close to the goal arrives (core.goal)
