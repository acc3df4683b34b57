"""What a perception stack on the mock would report: noisy tracks within sensing range."""

from __future__ import annotations

import json

import numpy as np

from vosc_mission.core.world import World
from vosc_mission.tracks import Track, encode_message

CHUNK = 100  # tracks per datagram (well under tracks.MAX_TRACKS and MAX_DATAGRAM)


class Perception:
    """Turns the true world at mission time t into track-feed v1 datagrams.

    Positions get independent Gaussian noise of std dev `noise` (m) per axis and carry the
    matching covariance noise^2 * I (m^2). Velocities are included only if `velocity`.
    """

    def __init__(self, world: World, sensing_range: float, noise: float, frame: str,
                 velocity: bool, rng: np.random.Generator) -> None:
        self.world = world
        self.sensing_range = float(sensing_range)
        self.noise = float(noise)
        self.frame = frame
        self.velocity = velocity
        self.rng = rng
        self._corrupt_k = 0

    def datagrams(self, t: float, vehicle_enu: np.ndarray, stamp: float) -> list[bytes]:
        """Track datagrams for mission time t (s; < 0 = still world) at UNIX time `stamp`."""
        obs = self.world.at(t).within(np.asarray(vehicle_enu, float), self.sensing_range)
        n = len(obs)
        pos = obs.position + (self.rng.normal(0.0, self.noise, (n, 3)) if self.noise > 0 else 0.0)
        cov = np.eye(3) * self.noise**2
        tracks = [
            Track(obs.ids[i], stamp, pos[i], float(obs.radius[i]),
                  obs.velocity[i] if self.velocity else None, cov)
            for i in range(n)
        ]
        if not tracks:
            return [encode_message([], stamp, self.frame)]
        return [encode_message(tracks[k : k + CHUNK], stamp, self.frame)
                for k in range(0, n, CHUNK)]

    def corrupt(self, good: bytes) -> bytes:
        """A malformed datagram in place of `good` (cycles through several kinds)."""
        self._corrupt_k += 1
        kind = self._corrupt_k % 5
        if kind == 0:
            return good[: max(1, len(good) // 2)]  # truncated JSON
        if kind == 1:
            return bytes(self.rng.integers(0, 256, 64, dtype=np.uint8))  # binary noise
        msg = json.loads(good)
        if kind == 2:
            msg["v"] = 99
        elif kind == 3:
            msg["frame"] = "body_frd"
        elif msg["tracks"]:
            msg["tracks"][0]["radius"] = -1.0
        else:
            msg["stamp"] = "soon"
        return json.dumps(msg).encode()
