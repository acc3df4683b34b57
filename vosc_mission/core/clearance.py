"""Closest approach to every obstacle over a flight, from positions fed in as they come.

Pure: the caller passes mission time, the vehicle's position (ENU, m) and the obstacles
at that time. Clearance = centre distance - obstacle radius - body radius (m); below
zero is contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vosc_mission.core.types import Obstacles


@dataclass
class Approach:
    """The closest approach to one obstacle so far."""

    clearance_m: float
    t_s: float
    source: str  # "virtual" (true position of a virtual obstacle) or "track" (an estimate)

    def as_dict(self) -> dict[str, float | str]:
        return {"clearance_m": round(self.clearance_m, 3), "t_s": round(self.t_s, 3),
                "source": self.source}


class ClearanceMonitor:
    """Per obstacle id, the smallest clearance seen and when; first contact remembered."""

    def __init__(self, body_radius: float) -> None:
        self.body_radius = float(body_radius)
        self.closest: dict[str, Approach] = {}
        self.first_contact: tuple[str, float, float] | None = None  # (id, t s, clearance m)

    def update(self, t: float, position: np.ndarray, obstacles: Obstacles, source: str) -> None:
        """Account for `obstacles` seen from `position` at mission time t (s)."""
        if len(obstacles) == 0:
            return
        dist = np.linalg.norm(obstacles.position - np.asarray(position, float), axis=1)
        clearance = dist - obstacles.radius - self.body_radius
        for oid, c in zip(obstacles.ids, clearance.tolist(), strict=True):
            best = self.closest.get(oid)
            if best is None or c < best.clearance_m:
                self.closest[oid] = Approach(c, t, source)
            if c < 0.0 and self.first_contact is None:
                self.first_contact = (oid, t, c)

    @property
    def min_clearance(self) -> float:
        """The smallest clearance over every obstacle (m); inf when none was seen."""
        return min((a.clearance_m for a in self.closest.values()), default=math.inf)

    def worst(self) -> tuple[str, Approach] | None:
        if not self.closest:
            return None
        oid = min(self.closest, key=lambda k: self.closest[k].clearance_m)
        return oid, self.closest[oid]

    def summary(self) -> dict[str, object]:
        worst = self.worst()
        return {
            "min_clearance_m": None if worst is None else round(worst[1].clearance_m, 3),
            "closest_obstacle": None if worst is None else worst[0],
            "contact": self.first_contact is not None,
            "first_contact": None if self.first_contact is None else {
                "id": self.first_contact[0], "t_s": round(self.first_contact[1], 3),
                "clearance_m": round(self.first_contact[2], 3)},
            "closest_approach": {k: a.as_dict() for k, a in sorted(self.closest.items())},
        }
