#!/usr/bin/env python3
"""CPU of the service's per-datagram and per-setpoint bookkeeping, in-process.

    python deploy/measure_parts.py [--n N] [--repeat R]
    python deploy/measure_parts.py --imports

Feeds N track datagrams (one track with a 3x3 covariance and no velocity, as the mock's
perception sends them) through `TrackIntake.process` into a `TrackTable` with the
flight log's `track` rows, and writes N setpoints' rows (`FlightLog.cycle`, `.obstacles`
with one obstacle, the per-cycle flush) plus the table's prediction, into a temporary
directory; prints one JSON object with the median over R repeats of the thread CPU time
(time.thread_time) per call, in µs. Run it against another build with
`env PYTHONPATH=/path/to/tree python -P deploy/measure_parts.py` (docs/hardware.md §8).
`--imports`: instead, VmRSS (MiB) after each import fly-mission makes, in order, and after
loading the planner's cached kernels, as [what, added, total] rows (run it fresh: the
numbers are this process's).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

T0 = 1.7e9  # UNIX s of the first datagram


def _datagrams(n: int, rng: Any) -> list[tuple[bytes, float]]:
    import numpy as np

    from vosc_mission.tracks import Track, encode_message

    out = []
    for k in range(n):
        stamp = T0 + 0.05 * k
        pos = np.array([12.0, 6.0 - 0.1 * k, 2.5]) + rng.normal(0.0, 0.05, 3)
        tr = Track("crosser", stamp, pos, 1.0, None, np.eye(3) * 0.0025)
        out.append((encode_message([tr], stamp), stamp + 0.002))
    return out


def _per_call(fn, n: int) -> float:
    start = time.thread_time()
    for k in range(n):
        fn(k)
    return (time.thread_time() - start) / n * 1e6


def run_once(n: int, seed: int) -> dict[str, float]:
    """µs of thread CPU per call of each part, one pass of n datagrams and n setpoints."""
    import numpy as np

    from vosc_mission.core.tracking import TrackingParams, TrackTable
    from vosc_mission.service.flightlog import FlightLog
    from vosc_mission.service.receiver import TrackIntake, TrackReceiver

    rng = np.random.default_rng(seed)
    grams = _datagrams(n, rng)
    with tempfile.TemporaryDirectory() as tmp:
        log = FlightLog(Path(tmp) / "log")
        table = TrackTable(TrackingParams(meas_std=0.05))
        receiver = TrackReceiver("127.0.0.1", 0)
        intake = TrackIntake(receiver, table, max_age=1.0, max_future=0.5,
                             on_track=lambda tr, arrival: log.track(1.0, arrival, tr))

        def datagram(k: int) -> None:
            data, arrival = grams[k]
            receiver.push(data, arrival)
            intake.process(0.005, now_unix=lambda: arrival)

        out = {"datagram_us": _per_call(datagram, n)}
        z = np.zeros(3)
        flush = getattr(log, "maybe_flush", log.flush)  # this tree's per-cycle flush
        ids, pos = ("crosser",), np.array([[12.0, 0.0, 2.5]])
        vel, rad, cov = np.array([[0.0, -2.0, 0.0]]), np.array([1.0]), np.eye(3)[None] * 0.01

        def setpoint(k: int) -> None:
            t = 0.02 * k
            log.cycle(t, z, z, z, "track", 0, False, 1, 0.2, 90.0, z, 1, 3.0, 0.1, 8.0,
                      T0 + t, "OFFBOARD")
            log.obstacles(t, ids, pos, rad, vel, cov)
            flush()

        out["setpoint_log_us"] = _per_call(setpoint, n)
        end = T0 + 0.05 * n
        out["table_prediction_us"] = _per_call(lambda k: table.obstacles(end + 1e-4 * k), n)
        log.close()
        receiver.close()
    return out


def _import_numpy() -> None:
    import numpy  # noqa: F401


def _import_filterpy() -> None:
    import filterpy.kalman  # noqa: F401


def _import_csgraph() -> None:
    import scipy.sparse.csgraph  # noqa: F401


def _import_numba() -> None:
    import numba  # noqa: F401


def _import_mavsdk() -> None:
    import mavsdk  # noqa: F401


def _import_log_and_cli() -> None:
    import lz4.frame  # noqa: F401
    import mcap.writer  # noqa: F401
    import typer  # noqa: F401
    import yaml  # noqa: F401


def _import_fly_mission() -> None:
    import vosc_mission.commands.fly  # noqa: F401
    import vosc_mission.planners  # noqa: F401
    import vosc_mission.service.app  # noqa: F401
    import vosc_mission.vehicle.mavsdk_link  # noqa: F401


IMPORTS = (
    ("numpy", _import_numpy),
    ("filterpy.kalman (with it scipy.stats, .sparse, .linalg)", _import_filterpy),
    ("scipy.sparse.csgraph after filterpy", _import_csgraph),
    ("numba", _import_numba),
    ("mavsdk", _import_mavsdk),
    ("mcap, lz4, yaml, typer", _import_log_and_cli),
    ("the fly-mission command's modules", _import_fly_mission),
)


def _rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


def imports_rss() -> list[tuple[str, float, float]]:
    """[what, MiB added, MiB total] after Python, each import and the loaded kernels."""
    rows = [("python", 0.0, _rss_mib())]
    for name, load in IMPORTS:
        load()
        rows.append((name, 0.0, _rss_mib()))
    from vosc_mission import kernel_cache
    from vosc_mission.core.vosc import warm_up

    kernel_cache.configure()  # as fly-mission: the kernels from the cache, not compiled here
    warm_up()
    rows.append(("the planner's kernels loaded from the cache", 0.0, _rss_mib()))
    return [(n, round(t - (rows[k - 1][2] if k else t), 1), round(t, 1))
            for k, (n, _, t) in enumerate(rows)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000, help="datagrams and setpoints per repeat")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--imports", action="store_true", help="the RSS of each import instead")
    ns = p.parse_args(argv)
    if ns.imports:
        print(json.dumps(imports_rss()))
        return 0
    runs = [run_once(ns.n, seed) for seed in range(ns.repeat)]
    print(json.dumps({k: round(statistics.median(r[k] for r in runs), 1) for k in runs[0]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
