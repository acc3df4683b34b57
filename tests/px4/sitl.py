"""PX4 SITL (SIH quadrotor) for tests: start an instance, record its true state, stop it.

The flight stack lives outside the repository (`../shared/px4-sitl/run-sih.sh`, or the
directory named by VOSC_PX4_SITL). Instance N has its own ports: MAVSDK listens on
udpin://127.0.0.1:(14540+N); SIH's true state (HIL_STATE_QUATERNION, 25 Hz) goes to
127.0.0.1:(19410+N). The truth, not the EKF estimate nor the service's own log, is what
the tests judge a flight by.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius (flat-earth conversion near home)
TRUTH_BASE_PORT = 19410  # SIH sends HIL_STATE_QUATERNION to 127.0.0.1:(19410 + instance)
API_BASE_PORT = 14540  # PX4's offboard/API link sends to 127.0.0.1:(14540 + instance)
GCS_PORT = 14550  # every instance's GCS link sends LOCAL_POSITION_NED here (sysid = instance + 1)


def sitl_dir() -> Path | None:
    """The PX4 SITL directory (holding run-sih.sh), or None where it is absent."""
    env = os.environ.get("VOSC_PX4_SITL")
    candidates = [Path(env)] if env else []
    candidates += [ROOT.parent / "shared" / "px4-sitl", ROOT.parent.parent / "shared" / "px4-sitl"]
    for c in candidates:
        if (c / "run-sih.sh").is_file():
            return c
    return None


SKIP_REASON = ("PX4 SITL not found: expected ../shared/px4-sitl/run-sih.sh next to the "
               "repository (or set VOSC_PX4_SITL to its directory)")


@dataclass
class Sitl:
    """One running PX4 SITL instance."""

    pid: int
    instance: int
    mavsdk_url: str
    workdir: Path
    estimate: EstimateRecorder | None = None  # PX4's LOCAL_POSITION_NED from the GCS link

    @property
    def truth_port(self) -> int:
        return TRUTH_BASE_PORT + self.instance

    def stop(self) -> None:
        """SIGTERM the PX4 process group, SIGKILL after 5 s."""
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 2.0)):
            try:
                os.killpg(self.pid, sig)
            except ProcessLookupError:
                return
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline:
                try:
                    os.kill(self.pid, 0)
                except ProcessLookupError:
                    return
                time.sleep(0.05)


def start_sitl(workdir: Path, instance: int) -> Sitl:
    """Start PX4 SITL instance `instance` with fresh parameters in `workdir`."""
    base = sitl_dir()
    if base is None:
        raise RuntimeError(SKIP_REASON)
    out = subprocess.run([str(base / "run-sih.sh"), str(workdir), str(instance)],
                         capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        raise RuntimeError(f"run-sih.sh failed: {out.stderr.strip()[-2000:]}")
    info = json.loads(out.stdout.strip().splitlines()[-1])
    return Sitl(int(info["pid"]), int(info["instance"]), str(info["mavsdk_url"]), Path(workdir))


class _Recorder:
    """Records one MAVLink message type arriving on a local UDP port, in a thread."""

    MESSAGE = ""

    def __init__(self, port: int, sysid: int | None = None) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._sysid = sysid
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._sock.settimeout(0.2)
        self._rows: list[tuple[float, ...]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"rec-{port}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(4096)
            except (TimeoutError, socket.timeout, ConnectionRefusedError):
                continue
            except OSError:
                return
            now = time.time()
            for msg in self._mav.parse_buffer(data) or []:
                if msg.get_type() == self.MESSAGE and (
                        self._sysid is None or msg.get_srcSystem() == self._sysid):
                    row = self._row(now, msg)
                    with self._lock:
                        self._rows.append(row)

    def _row(self, now: float, m) -> tuple[float, ...]:
        raise NotImplementedError

    def rows(self) -> np.ndarray:
        """(N, 7) array: unix, x, y, z, vx, vy, vz (ENU, m and m/s)."""
        with self._lock:
            return np.array(self._rows, dtype=float).reshape(-1, 7)

    def wait_for_samples(self, n: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if len(self._rows) >= n:
                    return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()


class EstimateRecorder(_Recorder):
    """PX4's own local position estimate (LOCAL_POSITION_NED on the GCS link, 50 Hz), ENU.

    The frame missions are written in: the virtual obstacles live in it. Every instance
    sends to 127.0.0.1:14550; rows are kept for one system id (instance + 1).
    """

    MESSAGE = "LOCAL_POSITION_NED"

    def _row(self, now: float, m) -> tuple[float, ...]:
        return (now, m.y, m.x, -m.z, m.vy, m.vx, -m.vz)


class TruthRecorder(_Recorder):
    """SIH's true state (HIL_STATE_QUATERNION) as local ENU rows.

    The origin is the first sample's latitude/longitude/altitude (the vehicle stands on its
    home point when the recorder starts, before arming). Its difference to the estimate is
    the estimator's error, which a real obstacle at a surveyed position would add.
    """

    MESSAGE = "HIL_STATE_QUATERNION"

    def __init__(self, port: int) -> None:
        self._origin: tuple[float, float, float] | None = None
        super().__init__(port)

    def _row(self, now: float, m) -> tuple[float, ...]:
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
        if self._origin is None:
            self._origin = (lat, lon, alt)
        lat0, lon0, alt0 = self._origin
        north = math.radians(lat - lat0) * EARTH_RADIUS_M
        east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return (now, east, north, alt - alt0, m.vy * 0.01, m.vx * 0.01, -m.vz * 0.01)


@contextmanager
def sitl_starter(work: Path) -> Iterator[Callable[..., tuple[Sitl, TruthRecorder]]]:
    """`start(instance, estimate=True)` -> (running PX4 SITL in work/px4-N, its truth
    recorder); with `estimate`, `sitl.estimate` records PX4's local position from the GCS
    link (without, the shared GCS port 14550 stays free). Everything started is stopped
    on leaving, whatever happened."""
    started: list[tuple[Sitl, TruthRecorder]] = []

    def start(instance: int, estimate: bool = True) -> tuple[Sitl, TruthRecorder]:
        truth = TruthRecorder(TRUTH_BASE_PORT + instance)
        try:
            sitl = start_sitl(work / f"px4-{instance}", instance)
        except Exception:
            truth.close()
            raise
        started.append((sitl, truth))
        if estimate:
            sitl.estimate = EstimateRecorder(GCS_PORT, sysid=instance + 1)
        if not truth.wait_for_samples(5, 15.0):
            raise RuntimeError("no HIL_STATE_QUATERNION from SIH")
        return sitl, truth

    try:
        yield start
    finally:
        for sitl, truth in started:
            sitl.stop()
            truth.close()
            if sitl.estimate is not None:
                sitl.estimate.close()
