"""`vosc fly-mission` behind the CLI: mission + options -> a flight (optionally on the mock).

Without a connection URL the built-in mock vehicle is started with the mission's world on
free loopback ports; it sends its tracks to the service's listener (bound on port 0) and
writes its ground truth to LOG/vehicle/. MAVSDK then connects with udpout://.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from vosc_mission.mission import Mission, load_mission
from vosc_mission.service.config import DEFAULT_TRACKS_URL, ServiceConfig
from vosc_mission.service.flightlog import FlightLog, existing_flight_log
from vosc_mission.service.receiver import TrackReceiver, parse_udp_url
from vosc_mission.service.runner import FlightResult, FlightService

log = logging.getLogger(__name__)


class ServiceInputError(ValueError):
    """Bad option or unusable input; str() is one line (exit 2)."""


def default_log_dir() -> Path:
    return Path("flight-logs") / time.strftime("fly-%Y%m%dT%H%M%SZ", time.gmtime())


@contextlib.contextmanager
def _vehicle(mission_path: Path, connect: str | None, tracks_port: int, log_dir: Path,
             mock_args: Sequence[str]) -> Iterator[tuple[str, object | None]]:
    """(connection URL, mock handle or None): the given URL, or a freshly started mock."""
    if connect is not None:
        yield connect, None
        return
    from vosc_mission.vehicle.mock.process import start_mock

    log_dir.mkdir(parents=True, exist_ok=True)
    # MAVSDK listens on loopback (udpin://127.0.0.1:P) and the mock sends there: with
    # udpout MAVSDK would bind its socket on every interface and take MAVLink from anyone.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        sdk_port = int(probe.getsockname()[1])
    with (log_dir / "mock.log").open("w") as mock_log, start_mock(
        mission=str(mission_path),
        tracks_to=f"127.0.0.1:{tracks_port}",
        connect_to=[f"127.0.0.1:{sdk_port}"],
        log=str(log_dir / "vehicle"),
        stderr=mock_log,
        extra_args=list(mock_args),
    ) as mock:
        yield f"udpin://127.0.0.1:{sdk_port}", mock


def fly_mission(
    mission_path: Path,
    connect: str | None = None,
    tracks: str | None = None,
    log_dir: Path | None = None,
    rate_hz: float = 50.0,
    on_exit: str = "land",
    planner: str = "vosc",
    connect_timeout: float = 10.0,
    mission_timeout: float | None = None,
    mock_args: Sequence[str] = (),
    **overrides,
) -> FlightResult:
    """Fly one mission; returns the result (exit code, reason, summary). Raises
    ServiceInputError or vosc_mission.mission.MissionError for bad input."""
    mission: Mission = load_mission(mission_path)
    if not 1.0 <= rate_hz <= 500.0:
        raise ServiceInputError(f"--rate: {rate_hz:g} Hz outside [1, 500]")
    if not 0.0 <= float(overrides.get("tracks_timeout", 1.0)) <= 3600.0:
        raise ServiceInputError(f"--tracks-timeout: {overrides['tracks_timeout']:g} s outside [0, 3600]")
    if on_exit not in ("land", "hold"):
        raise ServiceInputError(f"--on-exit: expected land or hold, got {on_exit!r}")
    if connect is not None:
        from vosc_mission.vehicle.mavsdk_link import check_url

        try:
            check_url(connect)
        except ValueError as exc:
            raise ServiceInputError(str(exc)) from None
        except Exception as exc:  # LinkError is a RuntimeError
            raise ServiceInputError(str(exc)) from None
    try:
        host, port = parse_udp_url(tracks) if tracks else parse_udp_url(DEFAULT_TRACKS_URL)
    except ValueError as exc:
        raise ServiceInputError(str(exc)) from None
    if connect is None and not tracks:
        host, port = "127.0.0.1", 0  # built-in mock: a free port of our own
    log_dir = Path(log_dir) if log_dir is not None else default_log_dir()
    found = existing_flight_log(log_dir)
    if found is not None:
        raise ServiceInputError(f"--log: {log_dir} already holds a flight log ({found}); "
                                "give a new directory (nothing was overwritten)")
    from vosc_mission.planners import make_planner

    if planner == "vosc":  # before connecting: the first run on a machine compiles
        from vosc_mission.core.vosc import warm_up

        t0 = time.monotonic()
        warm_up()
        log.info("planner kernel ready in %.1f s (compiled on the first run, then cached)",
                 time.monotonic() - t0)
    try:
        planner_obj = make_planner(planner, mission)
    except (ValueError, RuntimeError) as exc:
        raise ServiceInputError(f"--planner: {exc}") from None
    receiver = TrackReceiver(host, port, queue_max=int(overrides.get("track_queue", ServiceConfig.track_queue)))
    try:
        host, port = receiver.bind()
    except OSError as exc:
        raise ServiceInputError(f"--tracks: cannot bind udp://{host}:{port}: {exc.strerror or exc}") from None
    if host not in ("127.0.0.1", "::1", "localhost"):
        log.warning("track listener bound to %s:%d: reachable from other machines", host, port)
    try:
        flight_log = FlightLog(log_dir)
    except OSError as exc:
        receiver.close()
        raise ServiceInputError(f"--log: cannot write {log_dir}: {exc.strerror or exc}") from None
    try:
        with _vehicle(Path(mission_path), connect, port, log_dir, mock_args) as (url, _mock):
            cfg = ServiceConfig(
                connect_url=url, log_dir=log_dir, tracks_host=host, tracks_port=port,
                rate_hz=rate_hz, on_exit=on_exit, connect_timeout=connect_timeout,
                mission_timeout=mission_timeout, planner=planner, **overrides,
            )
            switch = sys.getswitchinterval()
            sys.setswitchinterval(0.001)  # MAVSDK's callback threads hand the GIL back sooner
            try:
                return asyncio.run(_run(mission, cfg, receiver, planner_obj, flight_log))
            finally:
                sys.setswitchinterval(switch)
    finally:
        receiver.close()
        flight_log.close()


async def _run(mission: Mission, cfg: ServiceConfig, receiver: TrackReceiver, planner,
               flight_log: FlightLog) -> FlightResult:
    from vosc_mission.vehicle.mavsdk_link import MavsdkLink

    link = MavsdkLink()
    try:
        service = FlightService(mission, cfg, link, receiver, planner, flight_log)
        return await service.run()
    finally:
        await link.close()


def fly_cmd(mission: Path, connect: str | None, tracks: str | None, log_dir: Path | None,
            rate: float, on_exit: str, planner: str, connect_timeout: float,
            timeout: float | None, ready_timeout: float = 30.0,
            tracks_timeout: float = 1.0, mock_plant: str | None = None) -> int:
    """The CLI's fly-mission: prints one result line (stdout) or one error line (stderr)."""
    from vosc_mission.mission import MissionError

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        result = fly_mission(mission, connect, tracks, log_dir, rate, on_exit, planner,
                             connect_timeout, timeout, ready_timeout=ready_timeout,
                             tracks_timeout=tracks_timeout,
                             mock_args=("--plant", mock_plant) if mock_plant else ())
    except (MissionError, ServiceInputError) as exc:
        print(f"vosc fly-mission: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"vosc fly-mission: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # the built-in mock did not start (MockError)
        print(f"vosc fly-mission: built-in mock vehicle: {exc}", file=sys.stderr)
        return 3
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
    if connect is None:
        print(_ground_truth_line(mission, Path(s.get("log_dir", ""))), file=stream)
    return int(result.code)


def _ground_truth_line(mission_path: Path, log_dir: Path) -> str:
    """One line judging the built-in mock's ground truth (goal, contact, clearance)."""
    from vosc_mission.sim.metrics import RunLogError, judge_run

    truth = log_dir / "vehicle"
    try:
        v = judge_run(truth / "trajectory.csv", truth / "obstacles.csv", load_mission(mission_path))
    except (RunLogError, OSError, ValueError) as exc:
        return f"ground truth ({truth}): not judged ({exc})"
    contact = f"CONTACT at t = {v.contact_t_s:.2f} s" if v.contact else "no contact"
    goal = "goal reached" if v.reached_goal else "goal NOT reached"
    clearance = "" if v.min_clearance_m is None else f", min clearance {v.min_clearance_m:.2f} m"
    return f"ground truth ({truth}): {goal}, {contact}{clearance}"
