"""A fleet on the mock: every vehicle of a fleet mission in one world, one process.

Each vehicle is a `MockVehicle` with its own MAVLink and control sockets (its own ports,
its own MAVSDK), placed below its first waypoint; all share one `select` loop, the fleet
mission's obstacles and one world clock (mission time 0 at the first OFFBOARD entry of
any vehicle). Frame (docs/fleet.md): by default every vehicle's local origin is the fleet
mission's origin, so a service flies and publishes in that frame without conversion;
with `fleet_origins` "home" each vehicle's local origin is its home (its first waypoint's
east and north, on the ground), as PX4's EKF origin is, and the service converts
(`--origin`). Ground truth and perception are in the mission's frame either way.

Ground truth (`--log DIR`): DIR/vehicles.csv holds every vehicle (t, id, position,
velocity, ENU) and DIR/obstacles.csv the world, sampled together at --log-rate, t in s
since the mock started (one clock for all, take-off and landing included); DIR/<id>/ is
each vehicle's own mock log (setpoints, events, and its trajectory on its own mission
clock).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import select
import time
from pathlib import Path
from typing import IO

import numpy as np

from vosc_mission.vehicle.mock.config import MockConfig
from vosc_mission.vehicle.mock.server import MockVehicle

log = logging.getLogger("vosc.mock")

VEHICLES_HEADER = "t,id,x,y,z,vx,vy,vz"
OBSTACLES_HEADER = "t,id,x,y,z,radius"


class FleetMockError(ValueError):
    """A fleet option the mock cannot use (one line, naming the option and the ids)."""


class FleetMock:
    """Every vehicle of `fleet` (a FleetMission) on the mock; `open()`, then `run()`."""

    def __init__(self, config: MockConfig, fleet) -> None:
        self.cfg = config
        self.fleet = fleet
        ids = fleet.ids
        for option, table in (("--vehicle-connect", config.fleet_connect),
                              ("--vehicle-tracks", config.fleet_tracks)):
            for vid in table:
                if vid not in ids:
                    raise FleetMockError(f"{option}: {fleet.source} has no vehicle {vid!r} "
                                         f"(ids: {', '.join(ids)})")
        self.world = fleet.world(config.seed)
        self.boot = time.monotonic()
        self._stop = False
        self.vehicles: dict[str, MockVehicle] = {}
        for k, v in enumerate(fleet.vehicles):
            vcfg = dataclasses.replace(
                config, mission=None,
                bind=_nth(config.bind, k), control_bind=_nth(config.control_bind, k),
                connect_to=list(config.fleet_connect.get(v.id, ())),
                tracks_to=list(config.fleet_tracks.get(v.id, ())),
                log_dir=None if config.log_dir is None else Path(config.log_dir) / v.id,
                seed=None if config.seed is None else config.seed + k,
                exit_with_parent=False)
            start = v.mission.start
            origin = (np.array([start[0], start[1], 0.0]) if config.fleet_origins == "home"
                      else None)
            mock = MockVehicle(vcfg, v.mission, self.world, origin)
            mock.world_clock = self.world_time
            self.vehicles[v.id] = mock
        self.radius = {v.id: v.mission.vehicle.body_radius for v in fleet.vehicles}
        self._truth: dict[str, IO[str]] = {}
        self._parent = os.getppid()

    # ------------------------------------------------------------------ set-up
    def open(self) -> dict:
        """Bind every vehicle's sockets; returns {id: {mavlink_port, control_port,
        origin_enu}}."""
        ports = {}
        for vid, mock in self.vehicles.items():
            mav, ctl = mock.open()
            ports[vid] = {"mavlink_port": mav, "control_port": ctl,
                          "origin_enu": mock.origin_enu.tolist()}
        if self.cfg.log_dir is not None:
            out = Path(self.cfg.log_dir)
            out.mkdir(parents=True, exist_ok=True)
            for name, header in (("vehicles", VEHICLES_HEADER), ("obstacles", OBSTACLES_HEADER)):
                fh = open(out / f"{name}.csv", "w", encoding="utf-8", newline="")  # noqa: SIM115
                fh.write(header + "\n")
                self._truth[name] = fh
        return ports

    @property
    def mavlink_port(self) -> int:
        """The first vehicle's MAVLink port (the ready line lists every vehicle's)."""
        return next(iter(self.vehicles.values())).mavlink_port

    @property
    def control_port(self) -> int:
        return next(iter(self.vehicles.values())).control_port

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        for mock in self.vehicles.values():
            mock.close()
        for fh in self._truth.values():
            fh.close()
        self._truth.clear()

    def world_time(self, now: float) -> float | None:
        """Mission time of the shared world at monotonic `now`: from the first OFFBOARD
        entry of any vehicle (None before it: the world stands still)."""
        starts = [m.model.offboard_started_at for m in self.vehicles.values()
                  if m.model.offboard_started_at is not None]
        return None if not starts else now - min(starts)

    # --------------------------------------------------------------- the loop
    def run(self) -> None:
        """Serve every vehicle until request_stop() (or the parent dies, with
        exit_with_parent)."""
        now = time.monotonic()
        mocks = list(self.vehicles.values())
        for mock in mocks:
            mock.begin(now)
        socks = [s for m in mocks for s in m.sockets()]
        period = 1.0 / self.cfg.log_rate
        next_log, next_parent = now, now + 1.0
        while not self._stop:
            wake = min(min(m.next_wake() for m in mocks),
                       next_log if self._truth else math.inf)
            timeout = min(max(wake - time.monotonic(), 0.0), 0.05)
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:  # pragma: no cover - signal during select
                continue
            now = time.monotonic()
            for mock in mocks:
                mock.serve(ready, now)
            if self._truth and now >= next_log:
                self._log_truth(now)
                next_log = max(next_log + period, now - period)
            if self.cfg.exit_with_parent and now >= next_parent:
                next_parent = now + 1.0
                if os.getppid() != self._parent:
                    log.warning("parent process gone: exiting")
                    self._stop = True

    def _log_truth(self, now: float) -> None:
        t = self.world_time(now)
        stamp = now - self.boot
        rows = []
        for vid, mock in self.vehicles.items():
            p, v = mock.vehicle_enu()
            rows.append(f"{stamp:.4f},{vid}," + ",".join(f"{x:.4f}" for x in (*p, *v)) + "\n")
        self._truth["vehicles"].write("".join(rows))
        if len(self.world):
            obs = self.world.at(-1.0 if t is None else t)
            self._truth["obstacles"].write("".join(
                f"{stamp:.4f},{i},{q[0]:.4f},{q[1]:.4f},{q[2]:.4f},{r:.4f}\n"
                for i, q, r in zip(obs.ids, obs.position.tolist(), obs.radius.tolist(),
                                   strict=True)))
        for fh in self._truth.values():
            fh.flush()


def _nth(addr: tuple[str, int], k: int) -> tuple[str, int]:
    """The k-th vehicle's bind address: port + k, or 0 (a free port) for 0."""
    host, port = addr
    return (host, 0 if port == 0 else port + k)


def read_vehicles(path: Path) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """DIR/vehicles.csv -> (t (K,) s, ids (N,), positions (K, N, 3) m ENU); samples
    missing a vehicle are left out."""
    import csv

    by_t: dict[float, dict[str, list[float]]] = {}
    order: list[str] = []
    with path.open() as fh:
        for row in csv.DictReader(fh):
            t = float(row["t"])
            vid = row["id"]
            if vid not in order:
                order.append(vid)
            by_t.setdefault(t, {})[vid] = [float(row[c]) for c in ("x", "y", "z")]
    ts = sorted(t for t, d in by_t.items() if len(d) == len(order))
    pos = np.array([[by_t[t][v] for v in order] for t in ts], float).reshape(len(ts), len(order), 3)
    return np.array(ts, float), tuple(order), pos


def make_mock(config: MockConfig) -> MockVehicle | FleetMock:
    """The mock for `config`: a FleetMock when config.mission is a fleet mission, else one
    MockVehicle. Raises MissionError (bad mission), FleetMockError (fleet options without
    a fleet, or naming no vehicle of it)."""
    from vosc_mission.fleet.mission import is_fleet_file, load_fleet

    if config.mission is not None and is_fleet_file(config.mission):
        return FleetMock(config, load_fleet(config.mission))
    if config.fleet_connect or config.fleet_tracks:
        raise FleetMockError("--vehicle-connect/--vehicle-tracks: need a fleet mission "
                             f"(--mission with vehicles:), got {config.mission}")
    return MockVehicle(config)
