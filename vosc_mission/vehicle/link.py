"""The vehicle link contract: what the fly-mission service needs from an autopilot.

Frames: the link speaks PX4's local NED (north, east, down; m, m/s) and absolute yaw in
degrees (0 = north, 90 = east). ENU <-> NED conversion happens in core/frames.py, called
by the service, never here. Times are time.monotonic() seconds.

Every command coroutine raises LinkCommandError (or a subclass) when the vehicle refuses
or does not answer; `emergency_*` methods are synchronous and thread-safe so that a
watchdog thread can stop the vehicle while the event loop is stuck.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from vosc_mission.core.rangefloor import RangeReading


class LinkError(RuntimeError):
    """Base class of link failures; str() is one line for the operator."""


class ConnectTimeout(LinkError):
    """No autopilot heard within the connect timeout."""


class NoPosition(LinkError):
    """The vehicle did not report a usable local position (or armable) in time."""


class ConnectUrlError(LinkError, ValueError):
    """The connection URL is malformed or names a scheme MAVSDK cannot open (bad input)."""


# What `vosc check --connect` and `vosc fly-mission --connect` accept: MAVSDK 4's own
# schemes. The older udp:// and tcp:// are deprecated by MAVSDK and refused with the
# replacement named.
URL_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")


def check_url(url: str) -> str:
    """`url` if MAVSDK can open that kind of connection, else ConnectUrlError (one line)."""
    if url.startswith(("udp://", "tcp://")):
        old = url.split("://", 1)[0]
        example = "udpin://0.0.0.0:14540" if old == "udp" else "tcpout://HOST:5760"
        raise ConnectUrlError(
            f"--connect: {old}:// is deprecated by MAVSDK ({url!r}); use {old}in://HOST:PORT "
            f"to listen or {old}out://HOST:PORT to send (e.g. {example})")
    if not url.startswith(URL_SCHEMES) or len(url) <= url.index("://") + 3:
        raise ConnectUrlError(
            f"--connect: unsupported connection URL {url!r}; use udpin://0.0.0.0:14540, "
            "udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/ttyAMA0:921600"
        )
    if url.startswith("serial://") and not url.rsplit(":", 1)[-1].isdigit():
        raise ConnectUrlError(f"--connect: a serial URL needs a baud rate ({url!r})")
    return url


class LinkCommandError(LinkError):
    """A command was refused or not acknowledged. `.result` is the autopilot's answer."""

    def __init__(self, command: str, result: str) -> None:
        super().__init__(f"{command} failed: {result}")
        self.command = command
        self.result = result


class ArmDenied(LinkCommandError):
    """Arming refused."""


class TakeoffFailed(LinkCommandError):
    """Takeoff refused or the climb did not complete."""


class OffboardDenied(LinkCommandError):
    """Offboard start refused."""


@dataclass(frozen=True)
class VehicleState:
    """The latest telemetry snapshot. NaN where nothing has been received yet."""

    position_ned: np.ndarray  # (3,) m, local NED
    velocity_ned: np.ndarray  # (3,) m/s
    position_time: float  # monotonic s when the position arrived (-inf = never)
    armed: bool
    in_air: bool
    flight_mode: str  # e.g. "OFFBOARD", "HOLD", "LAND", "TAKEOFF", "UNKNOWN"
    connected: bool
    local_position_ok: bool
    armable: bool
    # (3, 3) m^2, local NED: the autopilot's own position covariance (None = not reported)
    position_covariance_ned: np.ndarray | None = None
    range_down: RangeReading | None = None  # the latest downward range reading, if any

    def position_age(self, now: float) -> float:
        """Seconds since the last position update (inf when never)."""
        return now - self.position_time


class VehicleLink(Protocol):
    """An autopilot reachable through some transport (MAVSDK for PX4, or a fake in tests)."""

    async def connect(self, url: str, timeout_s: float) -> None:
        """Open `url` and wait for an autopilot. Raises ConnectTimeout, LinkError (bad URL)."""
        ...

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        """Wait until a local position arrives and the vehicle is armable. Raises NoPosition."""
        ...

    def state(self) -> VehicleState:
        """The latest telemetry, without waiting."""
        ...

    def set_mode_listener(self, callback: Callable[[str], None] | None) -> None:
        """Call `callback(mode_name)` on the event loop whenever the flight mode changes."""
        ...

    async def arm(self) -> None: ...

    async def disarm(self) -> None: ...

    async def takeoff(self, altitude_m: float) -> None:
        """Command a takeoff to `altitude_m` above home (does not wait for the climb)."""
        ...

    async def land(self) -> None: ...

    async def hold(self) -> None: ...

    def set_velocity_ned(self, north: float, east: float, down: float, yaw_deg: float,
                         accel_ned: tuple[float, float, float] | None = None) -> None:
        """Send one velocity setpoint now (non-blocking, safe on the event loop), with an
        acceleration feed-forward (m/s^2 NED) when given."""
        ...

    async def start_offboard(self) -> None:
        """Switch to offboard; a setpoint must have been sent first. Raises OffboardDenied."""
        ...

    async def stop_offboard(self) -> None:
        """Leave offboard (PX4 goes to Hold)."""
        ...

    def emergency_brake(self) -> None:
        """Thread-safe: send a zero-velocity setpoint from any thread."""
        ...

    def emergency_hold(self) -> None:
        """Thread-safe, blocking (up to the command timeout): switch the vehicle to Hold."""
        ...

    async def close(self) -> None:
        """Release the transport; subscriptions end. Never commands the vehicle."""
        ...
