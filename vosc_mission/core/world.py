"""The obstacles' true motion, as a function of mission time. Shared by sim and mock."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vosc_mission.core.types import Obstacles


@dataclass(frozen=True)
class World:
    """N spheres moving at constant velocity from `position` at t = 0 (ENU).

    Obstacles with finite `lower`/`upper` bounds (N, 3) bounce off the box walls
    (specular reflection per axis); infinite bounds mean free flight.
    """

    ids: tuple[str, ...]
    position: np.ndarray  # (N, 3) m at t = 0
    velocity: np.ndarray  # (N, 3) m/s
    radius: np.ndarray  # (N,) m
    lower: np.ndarray  # (N, 3) m, -inf = unbounded
    upper: np.ndarray  # (N, 3) m, +inf = unbounded

    @staticmethod
    def free(ids, position, velocity, radius) -> World:
        p = np.asarray(position, float).reshape(-1, 3)
        n = len(p)
        return World(
            tuple(ids), p, np.asarray(velocity, float).reshape(-1, 3),
            np.asarray(radius, float).reshape(n),
            np.full((n, 3), -np.inf), np.full((n, 3), np.inf),
        )

    def __len__(self) -> int:
        return len(self.ids)

    def at(self, t: float) -> Obstacles:
        """True obstacle states at mission time t (s); t < 0 is treated as 0."""
        t = max(float(t), 0.0)
        raw = self.position + self.velocity * t
        vel = self.velocity.copy()
        bounded = np.isfinite(self.lower) & np.isfinite(self.upper)
        if bounded.any():
            lo = np.where(bounded, self.lower, 0.0)
            span = np.where(bounded, self.upper - self.lower, 1.0)
            span = np.maximum(span, 1e-9)
            phase = np.mod(raw - lo, 2.0 * span)
            folded = np.where(phase <= span, phase, 2.0 * span - phase)
            raw = np.where(bounded, lo + folded, raw)
            vel = np.where(bounded & (phase > span), -vel, vel)
        return Obstacles(self.ids, raw, vel, self.radius.copy(), None)

    def concat(self, other: World) -> World:
        return World(
            self.ids + other.ids,
            np.vstack([self.position, other.position]),
            np.vstack([self.velocity, other.velocity]),
            np.concatenate([self.radius, other.radius]),
            np.vstack([self.lower, other.lower]),
            np.vstack([self.upper, other.upper]),
        )
