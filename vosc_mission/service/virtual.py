"""Virtual obstacles: the mission's obstacles played as perfect tracks on the mission clock.

For avoidance tests on a real vehicle in an empty field, and for flights on PX4 SITL: the
mission's listed and random obstacles move as the simulator moves them (core.world), with
t = 0 at the confirmed offboard entry. They are merged with the real tracks before the
planner sees them; their true states go to DIR/virtual_obstacles.csv (the simulator's
obstacles.csv columns), so a flight can be judged against them afterwards.
"""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

import numpy as np

from vosc_mission.core.types import Obstacles
from vosc_mission.core.world import World

VIRTUAL_HEADER = "t,id,x,y,z,radius"


def merge(a: Obstacles, b: Obstacles) -> Obstacles:
    """One batch holding both; a missing covariance becomes zeros (known exactly)."""
    if len(a) == 0:
        return b
    if len(b) == 0:
        return a
    if a.covariance is None and b.covariance is None:
        cov = None
    else:
        cov = np.concatenate([
            a.covariance if a.covariance is not None else np.zeros((len(a), 3, 3)),
            b.covariance if b.covariance is not None else np.zeros((len(b), 3, 3)),
        ])
    return Obstacles(a.ids + b.ids, np.vstack([a.position, b.position]),
                     np.vstack([a.velocity, b.velocity]),
                     np.concatenate([a.radius, b.radius]), cov)


class VirtualObstacles:
    """The mission's world at mission time t, and its truth log."""

    def __init__(self, world: World, log_path: Path) -> None:
        self.world = world
        self._log: TextIO = log_path.open("x", buffering=1 << 16)
        self._log.write(VIRTUAL_HEADER + "\n")

    def __len__(self) -> int:
        return len(self.world)

    def at(self, t: float) -> Obstacles:
        """True obstacle states at mission time t (s), logged once per call."""
        obs = self.world.at(t)
        self._log.write("".join(
            f"{t:.4f},{i},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{r:.4f}\n"
            for i, p, r in zip(obs.ids, obs.position, obs.radius, strict=True)))
        return obs

    def flush(self) -> None:
        if not self._log.closed:
            self._log.flush()

    def close(self) -> None:
        if not self._log.closed:
            self._log.close()
