"""Body of `vosc check`: connect, read what the vehicle says (vehicle/mavsdk_link.py
`run_check`), judge it (preflight.py), print the report; it changes nothing on the vehicle."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

from vosc_mission.exit_codes import ExitCode


def _error(message: object) -> None:
    print(f"error: {message}", file=sys.stderr)


def check_cmd(
    connect: str | None, mission_path: Path | None, timeout_s: float, as_json: bool
) -> int:
    """Report on stdout, errors on stderr; exit 0 ready, 3 not ready (or the built-in mock
    did not start), 4 no vehicle, 2 bad input.

    Without `connect` it starts the built-in mock vehicle (with the mission's world when
    given) on a free loopback port and checks that, as fly-mission does.
    """
    from vosc_mission.mission import MissionError, load_mission
    from vosc_mission.preflight import assess, format_report
    from vosc_mission.vehicle.link import ConnectTimeout, ConnectUrlError, check_url

    if not (math.isfinite(timeout_s) and 0 < timeout_s <= 3600):
        _error(f"--timeout: must be in (0, 3600] s (got {timeout_s:g})")
        return ExitCode.BAD_INPUT
    try:
        if connect is not None:
            check_url(connect)
        mission = load_mission(mission_path) if mission_path is not None else None
    except (MissionError, ConnectUrlError) as err:
        _error(err)
        return ExitCode.BAD_INPUT
    from vosc_mission.vehicle.mavsdk_link import run_check

    try:
        if connect is None:
            from vosc_mission.vehicle.mock.process import MockError, start_mock

            try:
                with start_mock(mission=mission_path, stderr=subprocess.DEVNULL) as mock:
                    url = mock.mavsdk_url
                    report = run_check(url, timeout_s)
            except MockError as err:
                _error(f"the built-in mock vehicle did not start: {err}")
                return ExitCode.FAILED
        else:
            url = connect
            report = run_check(url, timeout_s)
    except ConnectUrlError as err:
        _error(err)
        return ExitCode.BAD_INPUT
    except ConnectTimeout as err:
        _error(err)
        return ExitCode.NO_VEHICLE
    result = assess(report, mission)
    if as_json:
        doc = {"connect": url, "mission": mission.source if mission else None}
        doc |= {"vehicle": report.to_dict()} | result.to_dict()
        print(json.dumps(doc, allow_nan=False, default=str))
    else:
        print(f"vehicle: {url}")
        print(format_report(report, result))
    return ExitCode.OK if result.ready else ExitCode.NOT_READY
