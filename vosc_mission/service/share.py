"""Publication of the vehicle's own state to its fleet peers, as track feed v1.

A fleet vehicle's service sends its state (position, velocity, body radius, and the
autopilot's own position covariance when it reports one) to every `--share
udp://HOST:PORT` (the peers' `--tracks` listeners), where it arrives as a track whose id
is the vehicle's id. Positions are in the fleet's shared frame (the link the publisher
reads is already in it: fleet.service.SharedFrameLink), frame `local_enu`, stamped with
the time the position was measured.

Bounded rate (`rate_hz`, 20 Hz by default), and never in a setpoint's way: during the
mission the setpoint loop calls `after_send` right after each setpoint went out, which
publishes when a period has passed; outside it (take-off, landing) a small task
publishes instead (`run`): while setpoints go out (one within LOOP_QUIET_S) that task
only reads the clock, so no publication ever runs between a plan and its send.
A position not newer than the last one published is not sent again (the receiver would
drop it as out of order). Sending never blocks (a non-blocking socket; a full buffer or
an unreachable peer is counted, not retried).
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np

from vosc_mission.core.frames import cov_ned_to_enu, ned_to_enu
from vosc_mission.tracks import Track, encode_message
from vosc_mission.vehicle.link import VehicleState

PUBLISH_HZ = 20.0  # publications per second, at most
LOOP_QUIET_S = 0.5  # s without a setpoint after which the task publishes instead of the loop
LOOPBACK = ("127.0.0.1", "::1", "localhost")

log = logging.getLogger(__name__)


def parse_share_url(url: str) -> tuple[str, int]:
    """'udp://HOST:PORT' -> (host, port), port 1..65535. ValueError (one line) otherwise."""
    from vosc_mission.service.receiver import parse_udp_url

    try:
        host, port = parse_udp_url(url)
    except ValueError as exc:
        raise ValueError(str(exc).replace("--tracks", "--share", 1)) from None
    if port == 0:
        raise ValueError(f"--share: port 0 is not a destination ({url})")
    return host, port


def state_track(vehicle_id: str, radius: float, st: VehicleState, mono_now: float,
                unix_now: float) -> Track | None:
    """The track of the vehicle's own state `st` (shared frame, NED), stamped in UNIX time
    at the moment its position was measured; None while the position is not known."""
    pos = np.asarray(st.position_ned, float)
    vel = np.asarray(st.velocity_ned, float)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))
            and math.isfinite(st.position_time)):
        return None
    cov = None
    if st.position_covariance_ned is not None:
        c = cov_ned_to_enu(np.asarray(st.position_covariance_ned, float).reshape(3, 3))
        c = 0.5 * (c + c.T)
        if np.all(np.isfinite(c)):  # the feed takes only PSD covariances
            cov = c + max(-float(np.linalg.eigvalsh(c).min()), 0.0) * np.eye(3)
    stamp = unix_now - max(mono_now - st.position_time, 0.0)
    return Track(vehicle_id, stamp, ned_to_enu(pos), float(radius), ned_to_enu(vel), cov)


class StateSharer:
    """Sends the vehicle's state (from `state()`) to `targets` at most `rate_hz` times a
    second (module docstring). `counters`: sent, skipped (no new position), errors."""

    def __init__(self, vehicle_id: str, radius: float, targets: Sequence[tuple[str, int]],
                 state: Callable[[], VehicleState], rate_hz: float = PUBLISH_HZ) -> None:
        self.vehicle_id = vehicle_id
        self.radius = float(radius)
        self.targets = list(targets)
        self.state = state
        self.period = 1.0 / rate_hz
        self.counters: Counter[str] = Counter()
        self._last = -math.inf  # monotonic time of the last publication attempt
        self._last_hook = -math.inf  # monotonic time of the setpoint loop's last call
        self._last_position_time = -math.inf
        v6 = any(":" in host for host, _ in self.targets)
        self.sock = socket.socket(socket.AF_INET6 if v6 else socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if all(host in LOOPBACK for host, _ in self.targets):
            # else the first sendto binds it to every interface: a receive queue reachable
            # from the network (never read)
            self.sock.bind(("::1" if v6 else "127.0.0.1", 0))

    def after_send(self, now: float | None = None) -> None:
        """The setpoint loop's hook, called right after a setpoint went out (monotonic
        `now`): publish if a period has passed since the last publication."""
        now = time.monotonic() if now is None else now
        self._last_hook = now
        if now - self._last >= self.period:
            self.publish(now)

    def publish(self, now: float | None = None) -> bool:
        """Send the current state once to every target; False if there was nothing new."""
        now = time.monotonic() if now is None else now
        self._last = now
        st = self.state()
        if st.position_time <= self._last_position_time:
            self.counters["skipped"] += 1
            return False
        tr = state_track(self.vehicle_id, self.radius, st, now, time.time())
        if tr is None:
            self.counters["skipped"] += 1
            return False
        self._last_position_time = st.position_time
        data = encode_message([tr], tr.stamp)
        for addr in self.targets:
            try:
                self.sock.sendto(data, addr)
                self.counters["sent"] += 1
            except OSError:  # full buffer, peer not listening yet (ICMP), no route
                self.counters["errors"] += 1
        return True

    async def run(self) -> None:
        """Publish every period while the setpoint loop does not (until cancelled)."""
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(self.period)
            now = loop.time()
            if now - self._last_hook > LOOP_QUIET_S and now - self._last >= self.period:
                self.publish(now)

    def close(self) -> None:
        self.sock.close()
