"""`vosc fly-mission` behind the command layer: mission + options -> a flight (optionally on
the mock); commands/fly.py shows it.

Without a connection URL the built-in mock vehicle is started with the mission's world on
free loopback ports; it sends its tracks to the service's listener (bound on port 0) and
writes its ground truth to LOG/vehicle/. MAVSDK then connects with udpout://.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from vosc_mission.mission import Mission, load_mission
from vosc_mission.service.config import DEFAULT_TRACKS_URL, ServiceConfig
from vosc_mission.service.flightlog import FlightLog, existing_flight_log
from vosc_mission.service.receiver import TrackReceiver, parse_udp_url
from vosc_mission.service.runner import FlightResult, FlightService
from vosc_mission.service.status import FlightStatus

STATUS_EVERY_S = 0.25  # s between two status snapshots (~4 Hz)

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


def _bind_error(host: str, port: int, exc: OSError) -> str:
    """One line: the track listener's address cannot be bound, and what to give instead."""
    line = f"--tracks: cannot bind udp://{host}:{port}: {exc.strerror or exc}"
    if exc.errno == errno.EADDRINUSE:
        other = _free_port_near(host, port)
        shown = f"[{host}]" if ":" in host else host
        line += (f" (another program, perhaps another vosc, listens there): give another port,"
                 f" e.g. --tracks udp://{shown}:{other or 'OTHER'}, and send the tracks there")
    return line


def _free_port_near(host: str, port: int) -> int | None:
    """A UDP port above port that host can bind now, or None."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    for candidate in range(port + 1, min(port + 50, 65536)):
        with socket.socket(family, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind((host, candidate))
            except OSError:
                continue
            return candidate
    return None


def _check_port_free(host: str, port: int) -> None:
    """Raise ServiceInputError now if udp://host:port cannot be bound (port 0: any)."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise ServiceInputError(_bind_error(host, port, exc)) from None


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
    virtual_obstacles: bool = False,
    progress: Callable[[str], None] | None = None,
    on_status: Callable[[FlightStatus], None] | None = None,
    **overrides,
) -> FlightResult:
    """Fly one mission; returns the result (exit code, reason, summary). Raises
    ServiceInputError or vosc_mission.mission.MissionError for bad input. progress, if
    given, is told in one line what a long step (the kernel compile) is about to do;
    on_status, if given, gets a snapshot of the flight every STATUS_EVERY_S seconds (on the
    event loop: it must be quick) and a last one at the end.

    `virtual_obstacles`: play the mission's obstacles as tracks on the mission clock
    (service/virtual.py), merged with the real ones; meant for a real vehicle or PX4 SITL
    (the built-in mock already plays them as a perception stack would)."""
    mission: Mission = load_mission(mission_path)
    if not 1.0 <= rate_hz <= 500.0:
        raise ServiceInputError(f"--rate: {rate_hz:g} Hz outside [1, 500]")
    if not 0.0 <= float(overrides.get("tracks_timeout", 1.0)) <= 3600.0:
        raise ServiceInputError(f"--tracks-timeout: {overrides['tracks_timeout']:g} s outside [0, 3600]")
    if on_exit not in ("land", "hold"):
        raise ServiceInputError(f"--on-exit: expected land or hold, got {on_exit!r}")
    if connect is not None:
        from vosc_mission.vehicle.link import ConnectUrlError, check_url

        try:
            check_url(connect)
        except ConnectUrlError as exc:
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
    _check_port_free(host, port)  # now, not after the first run's compile (~50 s)
    from vosc_mission import kernel_cache
    from vosc_mission.planners import make_planner

    setting = kernel_cache.configure()
    # the first run on this machine compiles the kernels in a child process while MAVSDK
    # connects and the vehicle takes off (started below); offboard waits for them
    background = planner == "vosc" and setting.active and not kernel_cache.is_warm(setting.path)
    if planner == "vosc" and not background:  # load them (~1.5 s), or compile in memory
        from vosc_mission.core.vosc import warm_up

        if progress is not None:
            progress(kernel_cache.compile_notice(setting))
        t0 = time.monotonic()
        warm_up()
        log.info("planner kernel ready in %.1f s", time.monotonic() - t0)
    from vosc_mission.envelope import lift_ground_start

    # PX4 takes off to at least ground_takeoff_m; the route starts there
    flown = lift_ground_start(mission, float(overrides.get("ground_takeoff_m",
                                                           ServiceConfig.ground_takeoff_m)))
    try:
        planner_obj = make_planner(planner, flown)
    except (ValueError, RuntimeError) as exc:
        raise ServiceInputError(f"--planner: {exc}") from None
    receiver = TrackReceiver(host, port, queue_max=int(overrides.get("track_queue", ServiceConfig.track_queue)))
    try:
        host, port = receiver.bind()
    except OSError as exc:
        raise ServiceInputError(_bind_error(host, port, exc)) from None
    if host not in ("127.0.0.1", "::1", "localhost"):
        log.warning("track listener bound to %s:%d: reachable from other machines", host, port)
    try:
        flight_log = FlightLog(log_dir)
    except OSError as exc:
        receiver.close()
        raise ServiceInputError(f"--log: cannot write {log_dir}: {exc.strerror or exc}") from None
    virtual = None
    if virtual_obstacles:
        from vosc_mission.service.virtual import VirtualObstacles

        virtual = VirtualObstacles(mission.world(), log_dir / "virtual_obstacles.csv")
    build = None
    if background:
        try:
            build = kernel_cache.KernelBuild.start(setting)
        except OSError as exc:  # no child process: compile here, before connecting
            log.warning("cannot compile the planner's kernels in the background (%s)", exc)
            from vosc_mission.core.vosc import warm_up

            warm_up()
        if build is not None and progress is not None:
            progress(kernel_cache.build_notice(setting))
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
                return asyncio.run(_run(flown, cfg, receiver, planner_obj, flight_log, virtual,
                                        on_status, build))
            finally:
                sys.setswitchinterval(switch)
    finally:
        if build is not None:
            build.stop()
        receiver.close()
        flight_log.close()
        if virtual is not None:
            virtual.close()


async def _run(mission: Mission, cfg: ServiceConfig, receiver: TrackReceiver, planner,
               flight_log: FlightLog, virtual=None,
               on_status: Callable[[FlightStatus], None] | None = None,
               build=None) -> FlightResult:
    from vosc_mission.vehicle.mavsdk_link import MavsdkLink

    link = MavsdkLink()
    reporter = None
    try:
        from vosc_mission.planners import make_planner

        service = FlightService(mission, cfg, link, receiver, planner, flight_log, virtual,
                                make_planner=lambda m: make_planner(cfg.planner, m))
        service.kernel_build = build  # a kernel_cache.KernelBuild offboard waits for, or None
        if on_status is not None:
            def tell() -> None:  # at each phase change too: no short phase goes unseen
                with contextlib.suppress(Exception):
                    on_status(service.status())

            service.on_phase = tell
            reporter = asyncio.create_task(report_status(service.status, on_status))
        return await service.run()
    finally:
        if reporter is not None:
            reporter.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reporter
            with contextlib.suppress(Exception):
                on_status(service.status())  # the last phase, even if it was short
        await link.close()


async def report_status(snapshot: Callable[[], FlightStatus],
                        on_status: Callable[[FlightStatus], None],
                        every: float = STATUS_EVERY_S) -> None:
    """Hand a snapshot to on_status every `every` s until cancelled. A failing reporter
    stops reporting; it never touches the flight."""
    while True:
        try:
            on_status(snapshot())
        except Exception:
            log.exception("status reporting failed: no more status lines")
            return
        await asyncio.sleep(every)
