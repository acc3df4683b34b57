"""Options of the fly-mission service; its exit codes are `vosc_mission.exit_codes.ExitCode`
(documented in docs/service.md)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vosc_mission.exit_codes import ExitCode

__all__ = ["DEFAULT_TRACKS_URL", "ExitCode", "ServiceConfig"]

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
    tracks_coast: float = 3.0  # s at most flown on the last obstacle picture once the
    #                            perception is lost, before the mission ends (core/coast.py)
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
