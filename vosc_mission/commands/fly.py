"""Body of `vosc fly-mission`: the flight's status on stderr while it flies (unless quiet),
then one result line (stdout) or one error line (stderr); the flight is service/app.py's."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from vosc_mission.exit_codes import ExitCode
from vosc_mission.mission import load_mission
from vosc_mission.service.app import ServiceInputError, fly_mission


def fly_cmd(mission: Path, connect: str | None, tracks: str | None, log_dir: Path | None,
            rate: float, on_exit: str, planner: str, connect_timeout: float,
            timeout: float | None, ready_timeout: float = 30.0,
            tracks_timeout: float = 1.0, virtual_obstacles: bool = False,
            quiet: bool = False, mock_plant: str | None = None, vehicle: str | None = None,
            share: list[str] | None = None, origin: str | None = None,
            tracks_coast: float = 3.0) -> int:
    """`vosc fly-mission`: returns the exit code (docs/service.md; a fleet's vehicle with
    --vehicle, --share and --origin: docs/fleet.md)."""
    from vosc_mission.mission import MissionError
    from vosc_mission.service.status import AboveStatus, StatusPrinter

    printer = None
    if not quiet:
        import shutil

        printer = StatusPrinter(sys.stderr, tty=_is_tty(sys.stderr), on_exit=on_exit,
                                width=shutil.get_terminal_size((120, 24)).columns)
    logging.basicConfig(level=logging.WARNING,
                        stream=AboveStatus(printer) if printer is not None else sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        origin_enu = _origin(origin)
    except ValueError as exc:
        print(f"vosc fly-mission: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    try:
        try:
            result = fly_mission(mission, connect, tracks, log_dir, rate, on_exit, planner,
                                 connect_timeout, timeout, ready_timeout=ready_timeout,
                                 tracks_timeout=tracks_timeout, tracks_coast=tracks_coast,
                                 virtual_obstacles=virtual_obstacles,
                                 progress=None if quiet else _say,
                                 on_status=None if printer is None else printer.update,
                                 mock_args=("--plant", mock_plant) if mock_plant else (),
                                 vehicle=vehicle, share=tuple(share or ()), origin=origin_enu)
        finally:
            if printer is not None:
                printer.close()  # the last status line stays; what follows goes below it
    except (MissionError, ServiceInputError) as exc:
        print(f"vosc fly-mission: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except OSError as exc:
        print(f"vosc fly-mission: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except RuntimeError as exc:  # the built-in mock did not start (MockError)
        print(f"vosc fly-mission: built-in mock vehicle: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    if result.code == ExitCode.UNFLYABLE:  # the reason names the fix; nothing was flown
        print(f"vosc fly-mission: {result.reason} (exit {int(result.code)})", file=sys.stderr)
        return int(result.code)
    if result.code == ExitCode.CONNECT_TIMEOUT:
        print(f"vosc fly-mission: {result.reason} (exit 4): {connect_hint(connect or '')}",
              file=sys.stderr)
        return int(result.code)
    s = result.summary
    jitter = s.get("interval_jitter", {})
    latency = s.get("track_to_setpoint", {})
    stream = sys.stdout if result.code == 0 else sys.stderr
    print(
        f"{result.code.name.lower()} (exit {int(result.code)}): {result.reason}; "
        f"{s.get('setpoints', 0)} setpoints at {s.get('rate_hz')} Hz, jitter p99 "
        f"{jitter.get('p99_ms', 'n/a')} ms, track->setpoint p99 {latency.get('p99_ms', 'n/a')} ms; "
        f"log {s.get('log_dir', '')}",
        file=stream,
    )
    if s.get("min_clearance_m") is not None:
        print(f"closest approach: {s['closest_obstacle']} at clearance {s['min_clearance_m']:.2f} m"
              f"{' (CONTACT)' if s.get('contact') else ''}, from the vehicle's telemetry",
              file=stream)
    if connect is None:
        print(_ground_truth_line(mission, Path(s.get("log_dir", "")), vehicle), file=stream)
    return int(result.code)


def _origin(text: str | None) -> tuple[float, float, float] | None:
    """--origin E,N,U -> three finite floats (m), or None. ValueError (one line)."""
    if text is None:
        return None
    import math

    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"--origin: expected E,N,U (three numbers, m), got {text!r}")
    return vals  # type: ignore[return-value]


def connect_hint(url: str) -> str:
    """What to check when no autopilot answered on the MAVSDK URL url (one clause)."""
    scheme, _, rest = url.partition("://")
    port = rest.rpartition(":")[2]
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        return (f"is the flight controller on {device or rest} at {baud or 'its'} baud, with "
                "MAV_1_CONFIG = TELEM2 and MAV_1_MODE = Onboard? (docs/hardware.md)")
    if scheme == "udpin":
        return (f"is PX4 running and sending MAVLink to UDP port {port}? PX4 SITL sends to "
                "14540 + instance (--connect udpin://0.0.0.0:14540 for instance 0)")
    if scheme == "udpout":
        return (f"is PX4 running and listening on {rest}? PX4 SITL sends to 14540 + "
                "instance: prefer --connect udpin://0.0.0.0:14540")
    return "is PX4 running, and is this the address it talks to? (vosc check --connect URL)"


def _is_tty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def _say(line: str) -> None:
    print(f"vosc fly-mission: {line}", file=sys.stderr, flush=True)


def _ground_truth_line(mission_path: Path, log_dir: Path, vehicle: str | None = None) -> str:
    """One line judging the built-in mock's ground truth (goal, contact, clearance); for a
    fleet's vehicle, its own truth (LOG/vehicle/ID/) against the obstacles. The goal is
    judged within the mission's tolerance plus the error of the mock's estimate, which the
    service flies on."""
    from vosc_mission.sim.metrics import RunLogError, judge_run
    from vosc_mission.vehicle.mock.config import MockConfig
    from vosc_mission.vehicle.mock.estimate import goal_slack

    truth = log_dir / "vehicle"
    try:
        if vehicle is None:
            mission = load_mission(mission_path)
        else:
            from vosc_mission.fleet.mission import load_fleet
            from vosc_mission.fleet.service import pick_vehicle

            mission = pick_vehicle(load_fleet(mission_path), vehicle).mission
            truth = truth / vehicle
        v = judge_run(truth / "trajectory.csv", truth / "obstacles.csv", mission,
                      goal_slack=goal_slack(MockConfig()))
    except (RunLogError, OSError, ValueError) as exc:
        return f"ground truth ({truth}): not judged ({exc})"
    contact = f"CONTACT at t = {v.contact_t_s:.2f} s" if v.contact else "no contact"
    goal = "goal reached" if v.reached_goal else "goal NOT reached"
    clearance = "" if v.min_clearance_m is None else f", min clearance {v.min_clearance_m:.2f} m"
    return f"ground truth ({truth}): {goal}, {contact}{clearance}"
