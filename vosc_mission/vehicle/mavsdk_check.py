"""The MAVSDK side of `vosc check`: connect, read what the vehicle says, disconnect.

Reads firmware version (Info), health, flight mode, armed and RC state (Telemetry) and
the parameters in `preflight.PARAMS` (Param), into a `preflight.VehicleReport`. It never
arms, takes off, sets a parameter or sends a setpoint: a check changes nothing on the
vehicle.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from mavsdk import LogLevel, log_subscribe, log_unsubscribe
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.info import InfoError, InfoResult

from vosc_mission.preflight import INT_PARAMS, PARAMS, VehicleReport, assess, format_report
from vosc_mission.vehicle.mavsdk_link import read_param

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger("vosc_mission.mavsdk")
_LEVELS = {
    LogLevel.DEBUG: logging.DEBUG,
    LogLevel.INFO: logging.INFO,
    LogLevel.WARN: logging.WARNING,
    LogLevel.ERROR: logging.ERROR,
}


def _to_logging(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    """MAVSDK's C++ log lines to Python logging (else they go to stdout and spoil --json)."""
    mavsdk_log.log(_LEVELS.get(level, logging.INFO), "%s", message)
    return True  # handled: no default print


URL_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://", "udp://", "tcp://")


class CheckUrlError(ValueError):
    """The connection URL is malformed or cannot be opened (bad input)."""


class CheckTimeout(TimeoutError):
    """No autopilot heartbeat within the connection timeout."""


def validate_url(url: str) -> str:
    """The URL if it has a scheme MAVSDK knows; else CheckUrlError (one line)."""
    if not url.startswith(URL_SCHEMES) or len(url) <= url.index("://") + 3:
        raise CheckUrlError(
            f"--connect: unsupported connection URL ({url!r}); use e.g. "
            "udpin://0.0.0.0:14540, udpout://127.0.0.1:14580 or serial:///dev/ttyAMA0:921600"
        )
    if url.startswith("serial://") and url.rsplit(":", 1)[-1].isdigit() is False:
        raise CheckUrlError(f"--connect: serial URL needs a baud rate ({url!r})")
    return url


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
    Raises CheckUrlError (bad URL), CheckTimeout (no autopilot).
    """
    validate_url(url)
    log_subscribe(_to_logging)
    # Same component type as fly-mission (vehicle/mavsdk_link.py): PX4 does not count it
    # as a ground station, so disconnecting never looks like a GCS data-link loss.
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        try:
            await sdk.add_any_connection(url)
        except MavsdkConnectionError as e:
            raise CheckUrlError(f"--connect: cannot open {url!r} ({e})") from e
        system = await sdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise CheckTimeout(f"no autopilot heartbeat on {url} within {timeout_s:g} s")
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
        log_unsubscribe()


def run_check(url: str, timeout_s: float = 10.0, read_timeout_s: float = 5.0) -> VehicleReport:
    """Blocking `read_vehicle` for the CLI."""
    return asyncio.run(read_vehicle(url, timeout_s, read_timeout_s))


# Exit codes of `vosc check`.
EXIT_READY = 0
EXIT_BUG = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_READY = 3
EXIT_NO_VEHICLE = 4  # no autopilot heartbeat within --timeout


def check_cmd(
    connect: str | None, mission_path: Path | None, timeout_s: float, as_json: bool
) -> int:
    """Body of `vosc check`: report on stdout, errors on stderr, returns the exit code.

    Without `connect` it starts the built-in mock vehicle (with the mission's world when
    given) on a free loopback port and checks that, as fly-mission does.
    """
    from vosc_mission.mission import MissionError, load_mission

    if not (math.isfinite(timeout_s) and 0 < timeout_s <= 3600):
        print(f"error: --timeout: must be in (0, 3600] s (got {timeout_s:g})", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if connect is not None:
            validate_url(connect)
        mission = load_mission(mission_path) if mission_path is not None else None
    except (MissionError, CheckUrlError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if connect is None:
            from vosc_mission.vehicle.mock.process import MockError, start_mock

            try:
                with start_mock(mission=mission_path, stderr=subprocess.DEVNULL) as mock:
                    url = mock.mavsdk_url
                    report = run_check(url, timeout_s)
            except MockError as err:
                print(f"error: the built-in mock vehicle did not start: {err}", file=sys.stderr)
                return EXIT_BUG
        else:
            url = connect
            report = run_check(url, timeout_s)
    except CheckUrlError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except CheckTimeout as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_NO_VEHICLE
    result = assess(report, mission)
    if as_json:
        doc = {"connect": url, "mission": mission.source if mission else None}
        doc |= {"vehicle": report.to_dict()} | result.to_dict()
        print(json.dumps(doc, allow_nan=False, default=str))
    else:
        print(f"vehicle: {url}")
        print(format_report(report, result))
    return EXIT_READY if result.ready else EXIT_NOT_READY
