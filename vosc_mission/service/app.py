"""`vosc fly-mission` behind the command layer: mission + options -> a flight (optionally on
the mock); commands/fly.py shows it.

Without a connection URL the built-in mock vehicle is started with the mission's world on
free loopback ports; it sends its tracks to the service's listener (bound on port 0) and
writes its ground truth to LOG/vehicle/. MAVSDK then connects with udpout://.

A fleet mission is flown one vehicle per service (`vehicle`: its id, fleet/service.py):
its peers' states arrive as tracks on the listener and reach the planner as cooperative
obstacles, and its own state is published to `share` (service/share.py).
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

from vosc_mission.mission import Mission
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
             mock_args: Sequence[str], vehicle_id: str | None = None,
             ) -> Iterator[tuple[str, object | None]]:
    """(connection URL, mock handle or None): the given URL, or a freshly started mock
    (for a fleet vehicle: the fleet on the mock, with this vehicle linked to us)."""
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
    links = ({"tracks_to": f"127.0.0.1:{tracks_port}", "connect_to": [f"127.0.0.1:{sdk_port}"]}
             if vehicle_id is None else
             {"vehicle_tracks": [f"{vehicle_id}=127.0.0.1:{tracks_port}"],
              "vehicle_connect": [f"{vehicle_id}=127.0.0.1:{sdk_port}"]})
    with (log_dir / "mock.log").open("w") as mock_log, start_mock(
        mission=str(mission_path),
        **links,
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
    vehicle: str | None = None,
    share: Sequence[str] = (),
    origin: Sequence[float] | None = None,
    **overrides,
) -> FlightResult:
    """Fly one mission; returns the result (exit code, reason, summary). Raises
    ServiceInputError or vosc_mission.mission.MissionError for bad input. progress, if
    given, is told in one line what a long step (the kernel compile) is about to do;
    on_status, if given, gets a snapshot of the flight every STATUS_EVERY_S seconds (on the
    event loop: it must be quick) and a last one at the end.

    `virtual_obstacles`: play the mission's obstacles as tracks on the mission clock
    (service/virtual.py), merged with the real ones; meant for a real vehicle or PX4 SITL
    (the built-in mock already plays them as a perception stack would).

    `vehicle`: the id of the vehicle to fly from a fleet mission (required for one, refused
    for a single-vehicle mission); `share`: udp://HOST:PORT URLs its state is published
    to; `origin`: its local origin in the fleet's shared frame (ENU m, default 0, 0, 0)."""
    from vosc_mission.fleet.mission import load_any

    loaded = load_any(mission_path)
    role = _fleet_role(Path(mission_path), loaded, vehicle, share, origin)
    mission: Mission = loaded if role is None else role.mission
    targets = [_share_target(url) for url in share]
    fleet = None if role is None else FleetLink(role, targets, origin)
    if not 1.0 <= rate_hz <= 500.0:
        raise ServiceInputError(f"--rate: {rate_hz:g} Hz outside [1, 500]")
    if not 0.0 <= float(overrides.get("tracks_timeout", 1.0)) <= 3600.0:
        raise ServiceInputError(f"--tracks-timeout: {overrides['tracks_timeout']:g} s outside [0, 3600]")
    if not 0.0 <= float(overrides.get("tracks_coast", 3.0)) <= 60.0:
        raise ServiceInputError(f"--tracks-coast: {overrides['tracks_coast']:g} s outside [0, 60]")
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
    def new_planner(m: Mission):
        if role is None:
            return make_planner(planner, m)
        from vosc_mission.fleet.service import role_planner

        return role_planner(planner, m, role)

    try:
        planner_obj = new_planner(flown)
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

        world = mission.world() if role is None else loaded.world()
        virtual = VirtualObstacles(world, log_dir / "virtual_obstacles.csv")
    if fleet is not None:
        flight_log.event("fleet", None, vehicle=role.id, peers=list(role.peer_ids),
                         share=role.share, publish_to=[f"udp://{h}:{p}" for h, p in targets],
                         origin_enu=list(fleet.origin))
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
        with _vehicle(Path(mission_path), connect, port, log_dir, mock_args,
                      None if role is None else role.id) as (url, _mock):
            cfg = ServiceConfig(
                connect_url=url, log_dir=log_dir, tracks_host=host, tracks_port=port,
                rate_hz=rate_hz, on_exit=on_exit, connect_timeout=connect_timeout,
                mission_timeout=mission_timeout, planner=planner, **overrides,
            )
            switch = sys.getswitchinterval()
            sys.setswitchinterval(0.001)  # MAVSDK's callback threads hand the GIL back sooner
            try:
                return asyncio.run(_run(flown, cfg, receiver, planner_obj, flight_log, virtual,
                                        on_status, new_planner, fleet, build))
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
               new_planner: Callable[[Mission], object] | None = None,
               fleet: FleetLink | None = None, build=None) -> FlightResult:
    from vosc_mission.vehicle.mavsdk_link import MavsdkLink

    link = MavsdkLink() if fleet is None else fleet.wrap(MavsdkLink())
    reporter = publisher = None
    if new_planner is None:
        from vosc_mission.planners import make_planner

        def new_planner(m: Mission):
            return make_planner(cfg.planner, m)
    try:
        service = FlightService(mission, cfg, link, receiver, planner, flight_log, virtual,
                                make_planner=new_planner)
        service.kernel_build = build  # a kernel_cache.KernelBuild offboard waits for, or None
        if fleet is not None:  # peers stay where last seen; their silence is not perception's
            peers = frozenset(fleet.role.peer_ids)
            service.table.parked_ids = service.intake.peer_ids = peers
        if fleet is not None and fleet.sharer is not None:
            service.after_send = fleet.sharer.after_send
            publisher = asyncio.create_task(fleet.sharer.run())
        if on_status is not None:
            def tell() -> None:  # at each phase change too: no short phase goes unseen
                with contextlib.suppress(Exception):
                    on_status(service.status())

            service.on_phase = tell
            reporter = asyncio.create_task(report_status(service.status, on_status))
        return await service.run()
    finally:
        if publisher is not None:
            publisher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await publisher
        if fleet is not None:
            fleet.close()
        if reporter is not None:
            reporter.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reporter
            with contextlib.suppress(Exception):
                on_status(service.status())  # the last phase, even if it was short
        await link.close()


def _fleet_role(path: Path, loaded, vehicle: str | None, share: Sequence[str],
                origin: Sequence[float] | None):
    """The FleetRole to fly, or None for a single-vehicle mission; ServiceInputError (one
    line naming the file and the ids) when --vehicle and the file disagree."""
    from vosc_mission.fleet.mission import FleetMission
    from vosc_mission.fleet.service import pick_vehicle

    if isinstance(loaded, FleetMission):
        if vehicle is None:
            raise ServiceInputError(f"{path}: a fleet mission of {len(loaded.ids)} vehicles "
                                    f"({', '.join(loaded.ids)}): give --vehicle ID")
        return pick_vehicle(loaded, vehicle)
    for given, name in ((vehicle, "--vehicle"), (share or None, "--share"),
                        (origin, "--origin")):
        if given is not None:
            raise ServiceInputError(f"{path}: {name}: a single-vehicle mission (no vehicles:"
                                    " list, so no ids); fly it without --vehicle, --share "
                                    "and --origin")
    return None


def _share_target(url: str) -> tuple[str, int]:
    from vosc_mission.service.share import parse_share_url

    try:
        return parse_share_url(url)
    except ValueError as exc:
        raise ServiceInputError(str(exc)) from None


class FleetLink:
    """A fleet vehicle's part of the service: its link in the shared frame
    (fleet.service.SharedFrameLink) and the publication of its state (service.share)."""

    def __init__(self, role, targets: Sequence[tuple[str, int]],
                 origin: Sequence[float] | None) -> None:
        import numpy as np

        self.role = role
        self.targets = list(targets)
        self.origin = tuple(float(x) for x in (origin if origin is not None else (0, 0, 0)))
        if len(self.origin) != 3 or not all(np.isfinite(self.origin)):
            raise ServiceInputError(f"--origin: expected E,N,U in metres, got {origin!r}")
        self.sharer = None

    def wrap(self, link):
        """The link in the shared frame, and the publisher reading it."""
        import numpy as np

        from vosc_mission.fleet.service import SharedFrameLink
        from vosc_mission.service.share import StateSharer

        shared = SharedFrameLink(link, np.array(self.origin))
        if self.targets:
            self.sharer = StateSharer(self.role.id, self.role.body_radius, self.targets,
                                      shared.state)
        return shared

    def close(self) -> None:
        if self.sharer is not None:
            self.sharer.close()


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
