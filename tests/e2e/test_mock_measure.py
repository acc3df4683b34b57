"""Figures of the mock vehicle (printed, not asserted): run on demand with

    pytest -m slow tests/e2e/test_mock_measure.py -s

CPU share of the mock process, telemetry interval jitter seen by a ground station, the
setpoint stream as the vehicle received it from MAVSDK (setpoints.csv), and the track feed
with many obstacles in range.
"""

from __future__ import annotations

import asyncio
import csv
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw

from tests.fakes import Gcs, connect, mock
from vosc_mission.tracks import decode_message

pytestmark = [pytest.mark.slow, pytest.mark.bench, pytest.mark.e2e]


def cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(x: np.ndarray) -> str:
    return f"p50 {np.median(x):.2f} p99 {np.percentile(x, 99):.2f} max {x.max():.2f}"


def test_measure_cpu_jitter_and_setpoint_stream(tmp_path: Path) -> None:
    with mock(log=tmp_path) as m:
        g = Gcs(m.mavlink_port)
        g.hello()
        c0, t0 = cpu_seconds(m.pid), time.monotonic()
        msgs = g.collect(5.0)
        idle = (cpu_seconds(m.pid) - c0) / (time.monotonic() - t0)
        ts = np.array([t for t, x in msgs if x.get_type() == "LOCAL_POSITION_NED"])
        g.close()

        async def fly() -> float:
            sdk, system, _ = await connect(m.mavlink_port)
            act, off = ActionAsync(system), OffboardAsync(system)
            await act.arm()
            await off.set_velocity_ned(VelocityNedYaw(0, 0, -1, 0))
            await off.start()
            c0, t0 = cpu_seconds(m.pid), time.monotonic()
            for _ in range(250):  # 50 Hz for 5 s, like fly-mission
                await off.set_velocity_ned(VelocityNedYaw(0.5, 0, -0.2, 0))
                await asyncio.sleep(0.02)
            busy = (cpu_seconds(m.pid) - c0) / (time.monotonic() - t0)
            sdk.destroy()
            return busy

        busy = asyncio.run(fly())
    rows = list(csv.reader(open(tmp_path / "setpoints.csv")))[1:]
    recv = np.array([float(r[11]) for r in rows])  # kernel_time: kernel receive stamps
    assert len(ts) > 100 and len(recv) > 100
    print(f"\nmeasured: mock CPU idle {100 * idle:.1f} % of a core, flying with 50 Hz "
          f"setpoints {100 * busy:.1f} %")
    print(f"measured: LOCAL_POSITION_NED interval ms {pct(np.diff(ts) * 1e3)} (n={len(ts)})")
    print(f"measured: setpoints received {len(recv)}, interval ms {pct(np.diff(recv) * 1e3)}")


def test_measure_track_feed_with_many_obstacles(tmp_path: Path) -> None:
    mission = tmp_path / "crowd.yaml"
    mission.write_text(
        "name: crowd\nframe: local_enu\n"
        "vehicle: {max_speed: 3.0, max_accel: 3.0, body_radius: 0.3, sensing_range: 50.0}\n"
        "route: [[0, 0, 2.0], [40, 0, 2.0]]\n"
        "random_obstacles: {count: 200, seed: 1, bounds: {min: [-50, -50, 0], "
        "max: [60, 60, 20]}, radius: 0.3, speed: [0.2, 1.0]}\n"
        "perception: {position_noise: 0.1, rate: 20.0}\n"
    )
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    with mock(mission=mission, tracks_to=f"127.0.0.1:{rx.getsockname()[1]}", log=tmp_path) as m:
        c0, t0 = cpu_seconds(m.pid), time.monotonic()
        n, tracks = 0, 0
        while time.monotonic() - t0 < 4.0:
            tracks += len(decode_message(rx.recvfrom(65_535)[0]))
            n += 1
        dt = time.monotonic() - t0
        share = (cpu_seconds(m.pid) - c0) / dt
        late = m.status()["counters"]["late_steps"]
    rx.close()
    assert n > 0
    print(f"\nmeasured: 200 obstacles, {tracks / n:.0f} tracks per datagram, {n / dt:.1f} "
          f"datagrams/s, mock CPU {100 * share:.1f} % of a core, late physics steps {late}")
