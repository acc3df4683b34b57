"""The MAVSDK 4.x adapter (native binding), the only module that imports mavsdk:
`MavsdkLink` (the VehicleLink the fly-mission service flies through) and `read_vehicle`
(what `vosc check` reads), one log bridge and the URL check of vehicle/link.py.

Telemetry comes from mavsdk.asyncio's TelemetryAsync subscriptions (async generators
closed on exit). Offboard and Action use the synchronous plugins of the same system:
`set_velocity_ned` only queues one MAVLink message in the C++ core, so it is called
directly on the event loop (no thread hop on the hot path), and the watchdog thread can
brake or switch to Hold while the event loop is stuck. One Offboard instance only: each
instance re-sends its own last setpoint every 50 ms, so a second one would fight the first.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
from mavsdk import Configuration as SyncConfiguration
from mavsdk import Mavsdk as SyncMavsdk
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError, System
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.exceptions import MavsdkError
from mavsdk.logging import LogLevel, log_subscribe
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.info import InfoError, InfoResult
from mavsdk.plugins.offboard import (
    AccelerationNed,
    Offboard,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.plugins.param import ParamError, ParamResult

from vosc_mission.core.rangefloor import RangeReading
from vosc_mission.preflight import INT_PARAMS, PARAMS, VehicleReport
from vosc_mission.vehicle.link import (
    ArmDenied,
    ConnectTimeout,
    ConnectUrlError,
    LinkCommandError,
    LinkError,
    NoPosition,
    OffboardDenied,
    TakeoffFailed,
    VehicleState,
    check_url,
)

log = logging.getLogger(__name__)

TELEMETRY_RATE_HZ = 50.0  # requested LOCAL_POSITION_NED rate
ODOMETRY_RATE_HZ = 5.0  # requested ODOMETRY rate: only its position covariance is read
DOWNWARD_PITCH_DEG = 270.0  # MAVSDK's pitch of a downward range sensor (MAV_SENSOR_ROTATION_PITCH_270)
UNUSED_RATE_HZ = 1.0  # ATTITUDE and GLOBAL_POSITION_INT: streamed at 50 Hz, read by nobody here

_MAVSDK_LOG = logging.getLogger("mavsdk")
_LEVELS = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO,
           LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}
_log_routed = False


def route_mavsdk_log() -> None:
    """Send the C++ core's console messages to the Python logger "mavsdk" instead of
    stdout (where they would spoil `vosc check --json`). Idempotent."""
    global _log_routed
    if _log_routed:
        return
    _log_routed = True

    def forward(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        _MAVSDK_LOG.log(_LEVELS.get(level, logging.INFO), "%s", message)
        return True  # handled: no default print

    log_subscribe(forward)


def _result_name(exc: BaseException) -> str:
    result = getattr(exc, "result", None)
    return getattr(result, "name", None) or str(exc) or exc.__class__.__name__


async def read_param(param: ParamAsync, name: str, is_int: bool = False) -> tuple[float | int | None, str | None]:
    """(value, error) of one PX4 parameter; tries the other type on WRONG_TYPE.

    Not wrapped in a timeout on purpose: the call blocks a worker thread inside MAVSDK
    and returns TIMEOUT on its own (after its retries); cancelling the await would leave
    the thread running into a destroyed Mavsdk instance.
    """
    getters = [param.get_param_int, param.get_param_float]
    if not is_int:
        getters.reverse()
    error = "unknown"
    for getter in getters:
        try:
            return await getter(name), None
        except ParamError as e:
            error = e.result.name
            if e.result not in (ParamResult.WRONG_TYPE, ParamResult.TYPE_MISMATCH):
                return None, error
    return None, error


class MavsdkLink:
    """A PX4 vehicle through MAVSDK. Implements vosc_mission.vehicle.link.VehicleLink."""

    def __init__(self, component: str = "companion") -> None:
        route_mavsdk_log()
        kind = ComponentType.COMPANION_COMPUTER if component == "companion" else ComponentType.GROUND_STATION
        self._sdk = SyncMavsdk(SyncConfiguration.create_with_component_type(kind))
        self._raw: Any = None
        self._telemetry: TelemetryAsync | None = None
        self._action: Action | None = None
        self._offboard: Offboard | None = None
        self._tasks: set[asyncio.Task] = set()
        self._lock = threading.Lock()
        self._last_yaw_deg = 0.0
        self._pos = np.full(3, np.nan)
        self._vel = np.full(3, np.nan)
        self._pos_time = -math.inf
        self._pos_cov: np.ndarray | None = None
        self._range: RangeReading | None = None
        self._armed = False
        self._in_air = False
        self._mode = "UNKNOWN"
        self._connected = False
        self._local_ok = False
        self._armable = False
        self._mode_listener: Callable[[str], None] | None = None
        self._closed = False

    # ---- connection -------------------------------------------------------------
    async def connect(self, url: str, timeout_s: float) -> None:
        check_url(url)
        route_mavsdk_log()
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, self._sdk.add_any_connection_with_handle, url)
        except MavsdkError as exc:
            raise ConnectUrlError(f"--connect {url}: cannot open ({exc})") from None
        fut: asyncio.Future = loop.create_future()

        def on_result(system: Any) -> None:  # MAVSDK's callback thread
            loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(system))

        handle = self._sdk.first_autopilot_async(timeout_s, on_result)
        try:
            raw = await asyncio.wait_for(fut, timeout_s + 1.0)
        except asyncio.TimeoutError:
            raw = None
        finally:
            self._sdk.cancel_first_autopilot(handle)
        if raw is None:
            raise ConnectTimeout(f"no autopilot heard on {url} within {timeout_s:g} s")
        self._raw = raw
        self._connected = True
        system = System(raw)
        self._telemetry = TelemetryAsync(system)
        self._action = Action(raw)
        self._offboard = Offboard(raw)
        with contextlib.suppress(MavsdkError):
            await self._telemetry.set_rate_position_velocity_ned(TELEMETRY_RATE_HZ)
        for lower in (self._telemetry.set_rate_attitude_euler, self._telemetry.set_rate_position):
            with contextlib.suppress(MavsdkError):  # MAVSDK parses each one in its threads
                await lower(UNUSED_RATE_HZ)
        self._spawn(self._follow(self._telemetry.subscribe_position_velocity_ned(), self._on_pv))
        with contextlib.suppress(MavsdkError):
            await self._telemetry.set_rate_odometry(ODOMETRY_RATE_HZ)
        self._spawn(self._follow(self._telemetry.subscribe_odometry(), self._on_odometry))
        self._spawn(self._follow(self._telemetry.subscribe_distance_sensor(), self._on_range))
        self._spawn(self._follow(self._telemetry.subscribe_armed(), self._on_armed))
        self._spawn(self._follow(self._telemetry.subscribe_in_air(), self._on_in_air))
        self._spawn(self._follow(self._telemetry.subscribe_flight_mode(), self._on_mode))
        self._spawn(self._follow(self._telemetry.subscribe_health(), self._on_health))
        self._spawn(self._follow(system.is_connected_state(), self._on_connected))

    async def read_params(self, names: list[str]) -> dict[str, float | None]:
        """PX4 float parameters by name (None where one could not be read)."""
        param = ParamAsync(System(self._need(self._raw)))
        values = await asyncio.gather(*(read_param(param, n) for n in names))
        return {n: (None if v is None else float(v)) for n, (v, _) in zip(names, values, strict=True)}

    def _spawn(self, coro) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    @staticmethod
    async def _follow(gen: AsyncIterator, handler: Callable[[Any], None]) -> None:
        """Feed every item of a MAVSDK subscription to `handler`; always unsubscribe."""
        try:
            async for item in gen:
                handler(item)
        finally:
            await gen.aclose()  # type: ignore[attr-defined]

    def _on_pv(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        self._pos = np.array([p.north_m, p.east_m, p.down_m], dtype=float)
        self._vel = np.array([v.north_m_s, v.east_m_s, v.down_m_s], dtype=float)
        if np.all(np.isfinite(self._pos)) and np.all(np.isfinite(self._vel)):
            self._pos_time = time.monotonic()

    def _on_odometry(self, odom: Any) -> None:
        self._pos_cov = position_covariance(odom.pose_covariance.covariance_matrix)

    def _on_range(self, ds: Any) -> None:
        """A downward range reading, with the estimate's height when it arrived."""
        pitch = float(getattr(ds.orientation, "pitch_deg", math.nan))
        if not math.isclose(pitch % 360.0, DOWNWARD_PITCH_DEG, abs_tol=1.0):
            return  # not facing down: not the floor
        self._range = RangeReading(float(ds.current_distance_m), float(ds.minimum_distance_m),
                                   float(ds.maximum_distance_m), -float(self._pos[2]),
                                   time.monotonic())

    def _on_armed(self, armed: bool) -> None:
        self._armed = bool(armed)

    def _on_in_air(self, in_air: bool) -> None:
        self._in_air = bool(in_air)

    def _on_mode(self, mode: Any) -> None:
        name = getattr(mode, "name", str(mode))
        if name != self._mode:
            self._mode = name
            if self._mode_listener is not None:
                self._mode_listener(name)

    def _on_health(self, health: Any) -> None:
        self._local_ok = bool(health.is_local_position_ok)
        self._armable = bool(health.is_armable)

    def _on_connected(self, connected: bool) -> None:
        self._connected = bool(connected)

    def set_mode_listener(self, callback: Callable[[str], None] | None) -> None:
        """Call callback(mode_name) on the event loop whenever the flight mode changes."""
        self._mode_listener = callback

    def state(self) -> VehicleState:
        return VehicleState(
            position_ned=self._pos.copy(),
            velocity_ned=self._vel.copy(),
            position_time=self._pos_time,
            armed=self._armed,
            in_air=self._in_air,
            flight_mode=self._mode,
            connected=self._connected,
            local_position_ok=self._local_ok,
            armable=self._armable,
            position_covariance_ned=self._pos_cov,
            range_down=self._range,
        )

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            if st.local_position_ok and st.armable and math.isfinite(st.position_time):
                return st
            if time.monotonic() >= deadline:
                missing = []
                if not math.isfinite(st.position_time):
                    missing.append("no local position received")
                elif not st.local_position_ok:
                    missing.append("local position not ok")
                if not st.armable:
                    missing.append("not armable")
                raise NoPosition(f"vehicle not ready within {timeout_s:g} s: {', '.join(missing)}")
            await asyncio.sleep(0.05)

    # ---- commands ---------------------------------------------------------------
    def _need(self, plugin: Any) -> Any:
        if plugin is None:
            raise LinkError("not connected")
        return plugin

    async def _call(self, fn: Callable[[], Any], name: str, error: type[LinkCommandError]) -> None:
        try:
            await asyncio.get_running_loop().run_in_executor(None, fn)
        except (ActionError, OffboardError) as exc:
            raise error(name, _result_name(exc)) from None

    async def arm(self) -> None:
        await self._call(self._need(self._action).arm, "arm", ArmDenied)

    async def disarm(self) -> None:
        await self._call(self._need(self._action).disarm, "disarm", LinkCommandError)

    async def takeoff(self, altitude_m: float) -> None:
        action = self._need(self._action)
        await self._call(lambda: action.set_takeoff_altitude(float(altitude_m)),
                         "set takeoff altitude", TakeoffFailed)
        await self._call(action.takeoff, "takeoff", TakeoffFailed)

    async def land(self) -> None:
        await self._call(self._need(self._action).land, "land", LinkCommandError)

    async def hold(self) -> None:
        await self._call(self._need(self._action).hold, "hold", LinkCommandError)

    def set_velocity_ned(self, north: float, east: float, down: float, yaw_deg: float,
                         accel_ned: tuple[float, float, float] | None = None) -> None:
        offboard = self._need(self._offboard)
        self._last_yaw_deg = float(yaw_deg)
        vel = VelocityNedYaw(float(north), float(east), float(down), float(yaw_deg))
        try:
            if accel_ned is None:
                offboard.set_velocity_ned(vel)
            else:  # NaN position: PX4 controls velocity, the acceleration is feed-forward
                offboard.set_position_velocity_acceleration_ned(
                    PositionNedYaw(math.nan, math.nan, math.nan, float(yaw_deg)), vel,
                    AccelerationNed(*(float(a) for a in accel_ned)))
        except OffboardError as exc:
            raise LinkCommandError("set_velocity_ned", _result_name(exc)) from None

    async def start_offboard(self) -> None:
        await self._call(self._need(self._offboard).start, "offboard start", OffboardDenied)

    async def stop_offboard(self) -> None:
        await self._call(self._need(self._offboard).stop, "offboard stop", LinkCommandError)

    def emergency_brake(self) -> None:
        if self._offboard is None:
            return
        with self._lock, contextlib.suppress(MavsdkError):
            self._offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, self._last_yaw_deg))

    def emergency_hold(self) -> None:
        if self._action is None:
            return
        with self._lock:
            self._action.hold()

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for plugin in (self._offboard, self._action):
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
        self._offboard = self._action = None
        await asyncio.get_running_loop().run_in_executor(None, self._sdk.destroy)


# ---- vosc check: read what the vehicle says, change nothing ---------------------------
# Firmware version (Info), health, flight mode, armed and RC state (Telemetry) and the
# parameters in `preflight.PARAMS` (Param), into a `preflight.VehicleReport`. It never
# arms, takes off, sets a parameter or sends a setpoint.

HEALTH_SETTLE_S = 1.5  # s: SYS_STATUS comes at >= 1 Hz; the first Health after subscribing
#                        can be MAVSDK's initial all-false state (seen under load)


async def _first_health(telemetry: TelemetryAsync, timeout_s: float) -> Any:
    """The vehicle's Health (SYS_STATUS): the last message within HEALTH_SETTLE_S of the
    first one, so a stale initial state is replaced by the next report; None on timeout."""
    gen = telemetry.subscribe_health()
    loop = asyncio.get_running_loop()
    try:
        try:
            last = await asyncio.wait_for(gen.__anext__(), timeout_s)
        except asyncio.TimeoutError:
            return None
        until = loop.time() + HEALTH_SETTLE_S
        while (left := until - loop.time()) > 0:
            try:
                last = await asyncio.wait_for(gen.__anext__(), left)
            except asyncio.TimeoutError:
                break
        return last
    finally:
        await gen.aclose()


async def _version(info: InfoAsync, timeout_s: float) -> tuple[str | None, str | None]:
    """(firmware text, error) from AUTOPILOT_VERSION, retried until `timeout_s` (s)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            v = await info.get_version()
        except InfoError as e:
            if e.result != InfoResult.INFORMATION_NOT_RECEIVED_YET:
                return None, e.result.name
            if time.monotonic() >= deadline:
                return None, f"no AUTOPILOT_VERSION within {timeout_s:g} s"
            await asyncio.sleep(0.1)
            continue
        text = f"{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}"
        kind = getattr(v.flight_sw_version_type, "name", str(v.flight_sw_version_type))
        text += f" ({kind.lower()})"
        if v.flight_sw_git_hash:
            text += f" git {v.flight_sw_git_hash[:12]}"
        return text, None


async def read_vehicle(
    url: str, timeout_s: float = 10.0, read_timeout_s: float = 5.0
) -> VehicleReport:
    """Connect to `url`, wait up to `timeout_s` (s) for an autopilot and read its report.

    Health and version wait at most `read_timeout_s` (s); parameters end with MAVSDK's
    own timeout. What does not come is None in the report with the reason in `errors`.
    Raises ConnectUrlError (bad URL), ConnectTimeout (no autopilot).
    """
    check_url(url)
    route_mavsdk_log()
    # Same component type as fly-mission (MavsdkLink): PX4 does not count it
    # as a ground station, so disconnecting never looks like a GCS data-link loss.
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        try:
            await sdk.add_any_connection(url)
        except MavsdkConnectionError as e:
            raise ConnectUrlError(f"--connect: cannot open {url!r} ({e})") from e
        system = await sdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise ConnectTimeout(f"no autopilot heartbeat on {url} within {timeout_s:g} s")
        telemetry = TelemetryAsync(system)
        info = InfoAsync(system)
        param = ParamAsync(system)
        errors: dict[str, str] = {}

        names = list(PARAMS)
        health_msg, (firmware, fw_error), *values = await asyncio.gather(
            _first_health(telemetry, read_timeout_s),
            _version(info, read_timeout_s),
            *(read_param(param, n, n in INT_PARAMS) for n in names),
        )
        if fw_error:
            errors["firmware"] = fw_error
        if health_msg is None:
            errors["health"] = f"no SYS_STATUS within {read_timeout_s:g} s"
            health: dict[str, bool] = {}
        else:
            health = {k: bool(v) for k, v in vars(health_msg).items() if k.startswith("is_")}
        params: dict[str, float | int | None] = {}
        for name, (value, err) in zip(names, values, strict=True):
            params[name] = value
            if err:
                errors[name] = err
        mode = await telemetry.flight_mode()
        armed = await telemetry.armed()
        rc = await telemetry.rc_status()
        return VehicleReport(
            firmware=firmware,
            health=health,
            flight_mode=mode.name,
            armed=bool(armed),
            rc_available=bool(rc.is_available),
            params=params,
            errors=errors,
        )
    finally:
        sdk.destroy()


def run_check(url: str, timeout_s: float = 10.0, read_timeout_s: float = 5.0) -> VehicleReport:
    """Blocking `read_vehicle` (what `vosc check` runs)."""
    return asyncio.run(read_vehicle(url, timeout_s, read_timeout_s))


def position_covariance(upper: list[float]) -> np.ndarray | None:
    """The (3, 3) position block (m^2) of a MAVLink pose covariance: the row-major upper
    triangle of a 6x6 matrix (x, y, z, roll, pitch, yaw; 21 values). None when unknown
    (NaN first, too short, not finite, or not positive semi-definite)."""
    if len(upper) < 21 or not math.isfinite(upper[0]):
        return None
    xx, xy, xz, yy, yz, zz = (upper[i] for i in (0, 1, 2, 6, 7, 11))
    cov = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]], dtype=float)
    if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov)[0] < -1e-9:
        return None
    return cov
