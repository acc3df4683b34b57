"""Options of the mock vehicle: one dataclass, one argparse parser (shared by
`python -m vosc_mission.vehicle.mock` and `vosc mock-vehicle`). No pymavlink here."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # deg, deg, m AMSL (PX4 SITL's Zurich field)
SITL_TARGETS = (("127.0.0.1", 14540), ("127.0.0.1", 14550))


class ConfigError(ValueError):
    """An option value the mock cannot use; str() is one line naming the option."""


@dataclass(frozen=True)
class ScheduledFault:
    """A fault request (control-port `fault` keys) applied when mission time reaches `at`."""

    at: float  # s, mission time
    request: dict


@dataclass
class MockConfig:
    """Everything the mock needs to start. Units: s, m, Hz, m/s^2."""

    bind: tuple[str, int] = ("127.0.0.1", 0)
    connect_to: list[tuple[str, int]] = field(default_factory=list)
    control_bind: tuple[str, int] = ("127.0.0.1", 0)
    mission: Path | None = None
    seed: int | None = None
    home: tuple[float, float, float] = DEFAULT_HOME
    plant: str = "px4"  # "px4" (response.py, PX4 SITL's measured loop), "ideal" or "quad"
    rate: float = 100.0  # Hz, physics
    lag: float = 0.1  # s, velocity response
    max_accel: float | None = None  # m/s^2 (default: mission's, else MPC_ACC_HOR 3.0)
    health_delay: float = 0.5  # s before the vehicle is armable
    params: dict[str, float] = field(default_factory=dict)
    tracks_to: list[tuple[str, int]] = field(default_factory=list)
    track_rate: float | None = None  # Hz (default: mission perception.rate)
    track_noise: float | None = None  # m std dev (default: mission perception.position_noise)
    # m std dev per axis of the position estimate the mock reports in ODOMETRY (PX4 SIH
    # reported 0.21 m in flight); None = unknown.
    position_sigma: float | None = 0.21
    # s, correlation time T of the estimate's error (estimate.py), of std dev
    # position_sigma; None = the estimate is the truth.
    estimate_drift: float | None = 2.0
    track_frame: str = "local_enu"
    track_velocity: bool = False
    log_dir: Path | None = None
    log_rate: float = 50.0  # Hz, ground-truth rows
    # Faults at start.
    refuse_arm: bool = False
    refuse_offboard: bool = False
    ack_delay: float = 0.0  # s
    ack_drop: float = 0.0  # probability
    tracks_drop: float = 0.0  # probability
    tracks_corrupt: float = 0.0  # probability
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s^2 ENU
    scheduled: list[ScheduledFault] = field(default_factory=list)
    exit_with_parent: bool = False
    # A fleet mission: where each vehicle's MAVLink and tracks go (vehicle id -> addresses)
    fleet_connect: dict[str, list[tuple[str, int]]] = field(default_factory=dict)
    fleet_tracks: dict[str, list[tuple[str, int]]] = field(default_factory=dict)
    fleet_origins: str = "shared"  # "shared": one local origin; "home": each at its home


def _number_or_none(text: str, option: str, units: str, lo: float, hi: float,
                    low_open: bool = False) -> float | None:
    """An option's value: a number in [lo, hi] ((lo, hi] when low_open) of `units`
    ("metres", "seconds"), or the word none (None)."""
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{option}: {text!r} is neither {units} nor 'none'") from None
    if not ((lo < value) if low_open else (lo <= value)) or not value <= hi:
        bracket = "(" if low_open else "["
        raise ConfigError(f"{option}: {value:g} outside {bracket}{lo:g}, {hi:g}] {units[0]}")
    return value


def _hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ConfigError(f"{what}: expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise ConfigError(f"{what}: port {port!r} is not an integer") from None
    if not 0 <= p <= 65535:
        raise ConfigError(f"{what}: port {p} outside 0..65535")
    return host.strip("[]"), p


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        vals = tuple(float(x) for x in parts)
    except ValueError:
        raise ConfigError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"{what}: expected {n} finite comma-separated numbers, got {text!r}")
    return vals


def _window(text: str, what: str, key: str) -> ScheduledFault:
    at, dur = _floats(text.replace(":", ",", 1), 2, what)
    if at < 0 or dur <= 0:
        raise ConfigError(f"{what}: expected AT:FOR with AT >= 0 and FOR > 0, got {text!r}")
    return ScheduledFault(at, {key: dur})


def _probability(value: float, what: str) -> float:
    if not (0.0 <= value <= 1.0):
        raise ConfigError(f"{what}: probability {value:g} outside [0, 1]")
    return value


def _positive(value: float | None, what: str, lo: float = 0.0, hi: float = math.inf) -> None:
    if value is not None and not (lo < value <= hi):
        raise ConfigError(f"{what}: {value:g} outside ({lo:g}, {hi:g}]")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (house rule)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(prog: str = "python -m vosc_mission.vehicle.mock") -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog,
        description=(
            "Mock PX4 vehicle speaking MAVLink 2 over UDP (for the real MAVSDK). Prints one "
            'JSON line {"event": "ready", "mavlink_port": .., "control_port": ..} when ready, '
            "then logs to stderr. See docs/mock-vehicle.md."
        ),
    )
    a = p.add_argument
    g = p.add_argument_group("links")
    g.add_argument("--bind", default="127.0.0.1:0", metavar="HOST:PORT",
                   help="MAVLink UDP socket (default 127.0.0.1:0 = a free port, reported)")
    g.add_argument("--connect-to", action="append", default=[], metavar="HOST:PORT",
                   help="also send to HOST:PORT from the start (repeatable; PX4 SITL style)")
    g.add_argument("--sitl", action="store_true",
                   help="PX4 SITL convention: send to 127.0.0.1:14540 (API) and :14550 (GCS)")
    g.add_argument("--control", default="127.0.0.1:0", metavar="HOST:PORT",
                   help="JSON control port for faults and status (default 127.0.0.1:0)")
    g = p.add_argument_group("world")
    g.add_argument("--mission", type=Path, help="mission YAML: start below the first waypoint")
    g.add_argument("--seed", type=int, help="seed for random obstacles and track noise")
    g.add_argument("--home", default=",".join(str(x) for x in DEFAULT_HOME), metavar="LAT,LON,ALT",
                   help="geodetic position of the local origin (deg, deg, m AMSL)")
    g.add_argument("--tracks-to", action="append", default=[], metavar="HOST:PORT",
                   help="send obstacle tracks (track feed v1) to HOST:PORT (repeatable)")
    g.add_argument("--track-rate", type=float, help="Hz (default: mission perception.rate)")
    g.add_argument("--position-sigma", default="0.21", metavar="M|none",
                   help="position std dev per axis reported in ODOMETRY's covariance "
                        "(default 0.21 m, what PX4 SIH reports in flight; none = unknown)")
    g.add_argument("--estimate-drift", default="2", metavar="S|none",
                   help="the reported position wanders from the truth as PX4's estimate "
                        "does, by --position-sigma with correlation time S (default 2 s, "
                        "measured on PX4 SITL); none = report the truth")
    g.add_argument("--track-noise", type=float,
                   help="position noise std dev, m (default: mission perception.position_noise)")
    g.add_argument("--track-frame", choices=("local_enu", "local_ned"), default="local_enu")
    g.add_argument("--track-velocity", action="store_true", help="include true velocities")
    g = p.add_argument_group("fleet (--mission is a fleet mission: every vehicle in one world)")
    g.add_argument("--vehicle-connect", action="append", default=[], metavar="ID=HOST:PORT",
                   help="send vehicle ID's MAVLink to HOST:PORT (repeatable; as --connect-to)")
    g.add_argument("--vehicle-tracks", action="append", default=[], metavar="ID=HOST:PORT",
                   help="send vehicle ID's obstacle tracks to HOST:PORT (repeatable)")
    g.add_argument("--vehicle-origins", choices=("shared", "home"), default="shared",
                   help="shared (default): every vehicle's local origin is the mission's; "
                        "home: each vehicle's is its home below its first waypoint, as "
                        "PX4's EKF origin (the service then needs --origin)")
    g = p.add_argument_group("plant")
    g.add_argument("--plant", choices=("px4", "ideal", "point", "quad"), default="px4",
                   help="px4 (default): PX4 SITL's measured velocity response and PX4's "
                        "default limits (docs/px4-response.md); ideal (alias point): a point "
                        "mass following the command with --lag and --max-accel, speed limits "
                        "tuned to the mission; quad: a rotorpy quadrotor (quad extra)")
    g.add_argument("--rate", type=float, default=100.0, help="physics rate, Hz (default 100)")
    g.add_argument("--lag", type=float, default=0.1, help="velocity response time, s (0.1)")
    g.add_argument("--max-accel", type=float,
                   help="m/s^2 (default: mission vehicle.max_accel, else MPC_ACC_HOR = 3)")
    g.add_argument("--health-delay", type=float, default=0.5,
                   help="seconds until the vehicle is armable (default 0.5)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="initial PX4 parameter value (repeatable), e.g. MIS_TAKEOFF_ALT=5")
    g = p.add_argument_group("ground truth")
    g.add_argument("--log", "--log-dir", dest="log", type=Path, metavar="DIR",
                   help="write DIR/trajectory.csv, obstacles.csv, setpoints.csv, events.csv")
    g.add_argument("--log-rate", type=float, default=50.0, help="Hz (default 50)")
    g = p.add_argument_group("faults (also switchable at run time on the control port)")
    g.add_argument("--refuse-arm", action="store_true", help="deny every arm command")
    g.add_argument("--refuse-offboard", action="store_true", help="deny offboard mode")
    g.add_argument("--ack-delay", type=float, default=0.0, help="delay COMMAND_ACKs by s")
    g.add_argument("--ack-drop", type=float, default=0.0,
                   help="drop COMMAND_ACKs with this probability (command still executed)")
    g.add_argument("--tracks-drop", type=float, default=0.0, help="drop track datagrams, prob.")
    g.add_argument("--tracks-corrupt", type=float, default=0.0,
                   help="replace track datagrams by malformed ones, probability")
    g.add_argument("--wind", default="0,0,0", metavar="E,N,U",
                   help="constant acceleration bias, m/s^2 ENU")
    g.add_argument("--link-drop", action="append", default=[], metavar="AT:FOR",
                   help="at mission time AT s, drop the MAVLink link for FOR s (repeatable)")
    g.add_argument("--freeze-telemetry", action="append", default=[], metavar="AT:FOR",
                   help="at mission time AT s, stop position telemetry for FOR s")
    g.add_argument("--fault-at", action="append", default=[], metavar="AT:JSON",
                   help='at mission time AT s apply a control-port fault, e.g. 5:{"tracks_drop":1}')
    a("--exit-with-parent", action="store_true", help="exit when the parent process dies")
    return p


def config_from_args(ns: argparse.Namespace) -> MockConfig:
    """Validate parsed options into a MockConfig. Raises ConfigError (one line)."""
    cfg = MockConfig()
    cfg.bind = _hostport(ns.bind, "--bind")
    cfg.connect_to = [_hostport(x, "--connect-to") for x in ns.connect_to]
    if ns.sitl:
        cfg.connect_to += [t for t in SITL_TARGETS if t not in cfg.connect_to]
    cfg.control_bind = _hostport(ns.control, "--control")
    cfg.mission = ns.mission
    cfg.seed = ns.seed
    lat, lon, alt = _floats(ns.home, 3, "--home")
    if not (-89.0 <= lat <= 89.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(f"--home: latitude/longitude out of range in {ns.home!r}")
    cfg.home = (lat, lon, alt)
    cfg.tracks_to = [_hostport(x, "--tracks-to") for x in ns.tracks_to]
    if any(port == 0 for _, port in cfg.tracks_to):
        raise ConfigError("--tracks-to: port 0 is not a destination")
    _positive(ns.track_rate, "--track-rate", 0.0, 1000.0)
    if ns.track_noise is not None and not (0.0 <= ns.track_noise <= 100.0):
        raise ConfigError(f"--track-noise: {ns.track_noise:g} outside [0, 100] m")
    cfg.track_rate, cfg.track_noise = ns.track_rate, ns.track_noise
    cfg.position_sigma = _number_or_none(ns.position_sigma, "--position-sigma", "metres",
                                         0.0, 100.0)
    cfg.estimate_drift = _number_or_none(ns.estimate_drift, "--estimate-drift", "seconds",
                                         0.0, 600.0, low_open=True)
    cfg.track_frame, cfg.track_velocity = ns.track_frame, ns.track_velocity
    _positive(ns.rate, "--rate", 1.0, 2000.0)
    _positive(ns.lag, "--lag", 0.0, 10.0)
    _positive(ns.max_accel, "--max-accel", 0.0, 100.0)
    _positive(ns.log_rate, "--log-rate", 0.0, 1000.0)
    if not (0.0 <= ns.health_delay <= 600.0):
        raise ConfigError(f"--health-delay: {ns.health_delay:g} outside [0, 600] s")
    cfg.rate, cfg.lag, cfg.max_accel = ns.rate, ns.lag, ns.max_accel
    cfg.plant = "ideal" if ns.plant == "point" else ns.plant
    if cfg.plant == "quad":
        import importlib.util

        if importlib.util.find_spec("rotorpy") is None:
            raise ConfigError("--plant quad: needs rotorpy (pip install 'vosc-mission[quad]')")
    cfg.health_delay, cfg.log_dir, cfg.log_rate = ns.health_delay, ns.log, ns.log_rate
    from vosc_mission.vehicle.mock.px4 import PARAM_SPECS

    known = {s.name for s in PARAM_SPECS}
    for item in ns.param:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise ConfigError(f"--param: expected NAME=VALUE with NAME in {sorted(known)}, got {item!r}")
        (cfg.params[name],) = _floats(value, 1, f"--param {name}")
    cfg.refuse_arm, cfg.refuse_offboard = ns.refuse_arm, ns.refuse_offboard
    if not (0.0 <= ns.ack_delay <= 60.0):
        raise ConfigError(f"--ack-delay: {ns.ack_delay:g} outside [0, 60] s")
    cfg.ack_delay = ns.ack_delay
    cfg.ack_drop = _probability(ns.ack_drop, "--ack-drop")
    cfg.tracks_drop = _probability(ns.tracks_drop, "--tracks-drop")
    cfg.tracks_corrupt = _probability(ns.tracks_corrupt, "--tracks-corrupt")
    cfg.wind = _floats(ns.wind, 3, "--wind")  # type: ignore[assignment]
    cfg.scheduled = [_window(x, "--link-drop", "link_drop") for x in ns.link_drop]
    cfg.scheduled += [_window(x, "--freeze-telemetry", "freeze_telemetry") for x in ns.freeze_telemetry]
    for item in ns.fault_at:
        at_text, sep, body = item.partition(":")
        try:
            at = float(at_text)
            req = json.loads(body)
        except ValueError:
            raise ConfigError(f"--fault-at: expected AT:JSON, got {item!r}") from None
        if not sep or not isinstance(req, dict) or not math.isfinite(at) or at < 0:
            raise ConfigError(f"--fault-at: expected AT:JSON object with AT >= 0, got {item!r}")
        from vosc_mission.vehicle.mock.faults import validate_request

        try:
            validate_request(req)
        except ValueError as exc:
            raise ConfigError(f"--fault-at: {exc}") from None
        cfg.scheduled.append(ScheduledFault(at, req))
    cfg.scheduled.sort(key=lambda f: f.at)
    cfg.exit_with_parent = ns.exit_with_parent
    cfg.fleet_connect = _per_vehicle(ns.vehicle_connect, "--vehicle-connect")
    cfg.fleet_tracks = _per_vehicle(ns.vehicle_tracks, "--vehicle-tracks")
    cfg.fleet_origins = ns.vehicle_origins
    if any(port == 0 for dests in cfg.fleet_tracks.values() for _, port in dests):
        raise ConfigError("--vehicle-tracks: port 0 is not a destination")
    return cfg


def _per_vehicle(items: list[str], what: str) -> dict[str, list[tuple[str, int]]]:
    """ID=HOST:PORT items -> {id: [(host, port), ...]} (ids checked against the fleet later)."""
    table: dict[str, list[tuple[str, int]]] = {}
    for item in items:
        vid, sep, addr = item.partition("=")
        if not sep or not vid:
            raise ConfigError(f"{what}: expected ID=HOST:PORT, got {item!r}")
        table.setdefault(vid, []).append(_hostport(addr, what))
    return table
