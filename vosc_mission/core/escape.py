"""Escape from static pockets (reactive local minima) for the VOSC planner.

A closed pocket of touching static obstacles around the route holds a purely reactive
planner: every velocity that makes progress enters a cone, so it brakes and waits for
ever. `TrapMonitor` notices that (no progress along the global trajectory and no
displacement for stuck_time s, and slow now), replaces the static cluster that holds the vehicle by ONE
virtual sphere enclosing it (`cluster_sphere`), backs the vehicle out along the way it
came (breadcrumbs of its own path, which was flyable) until it is outside that sphere,
and then hands the sphere to the planner as an extra static obstacle, so that the skip
past blocked route stretches and the VOSC filter go around the whole cluster. The
sphere is dropped once the global progress passes the point where the route leaves it,
or after virtual_ttl s; a back-off that reaches no breadcrumb for backoff_stall s is given
up together with its sphere. Thresholds: core.tuning.EscapeTuning.

Pure: time is an argument. ENU, m, s, m/s.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from vosc_mission.core.guidance import norm3
from vosc_mission.core.tuning import EscapeTuning

# The thresholds and times (stuck_time, static_speed, seed_gap, touch_gap, backoff_clear,
# crumb_dt, crumbs, virtual_ttl, backoff_stall, max_virtual) are data: core.tuning.EscapeTuning.


@dataclass(frozen=True)
class Sphere:
    """A virtual obstacle: centre (3,) m, inflated radius R~ (m), trajectory time (s) at
    which the route leaves it (inf when it does not), creation time (s)."""

    centre: np.ndarray
    radius: float
    exit_s: float
    created: float


def cluster_sphere(p: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                   route_pts: np.ndarray, seed_gap: float = EscapeTuning.seed_gap,
                   touch_gap: float = EscapeTuning.touch_gap
                   ) -> tuple[np.ndarray, float] | None:
    """Bounding sphere (centre (3,) m, radius m) of the static cluster that holds `p`.

    centres (N, 3) m and inflated radii R~ (N,) m of the static obstacles; route_pts
    (K, 3) m: the global trajectory ahead. Seeds: obstacles whose inflated surface lies
    within seed_gap (m) of the vehicle or that the route ahead runs into; the cluster is every
    obstacle connected to a seed through surface gaps below touch_gap (m). None when there is
    no seed.
    """
    n = len(radii)
    if n == 0:
        return None
    gap_v = np.linalg.norm(centres - p, axis=1) - radii
    seed = gap_v < seed_gap
    if len(route_pts):
        diff = route_pts[:, None, :] - centres[None]
        seed |= (np.einsum("kni,kni->kn", diff, diff) < (radii * radii)[None]).any(axis=0)
    if not seed.any():
        return None
    dc = np.linalg.norm(centres[:, None, :] - centres[None], axis=2)
    adj = dc < radii[:, None] + radii[None] + touch_gap
    _, label = connected_components(csr_matrix(adj), directed=False)
    member = np.isin(label, np.unique(label[seed]))
    c, r = centres[member], radii[member]
    mid = 0.5 * ((c - r[:, None]).min(axis=0) + (c + r[:, None]).max(axis=0))
    rad = float((np.linalg.norm(c - mid, axis=1) + r).max())
    return mid, rad


class TrapMonitor:
    """Trap detection, back-off and virtual spheres for one planner (see module doc).

    stuck_radius (m): moving farther than this from the last mark counts as displacement;
    stuck_speed (m/s): a vehicle faster than this is getting out by itself; tuning: the
    thresholds and times.
    """

    def __init__(self, stuck_radius: float, stuck_speed: float = np.inf,
                 tuning: EscapeTuning | None = None) -> None:
        self.tuning = tuning if tuning is not None else EscapeTuning()
        self.stuck_radius = float(stuck_radius)
        self.stuck_speed = float(stuck_speed)
        self.spheres: list[Sphere] = []
        self.backoff: Sphere | None = None  # sphere being backed out of
        self.traps = 0
        self._crumbs: deque[np.ndarray] = deque(maxlen=self.tuning.crumbs)
        self._crumb_t = -np.inf
        self._mark: tuple[float, float, np.ndarray] | None = None
        self._crumb_reached = -np.inf

    def update(self, t: float, p: np.ndarray, progress: float, speed: float = 0.0) -> bool:
        """Record the state; True when the vehicle has been stuck for stuck_time s and is
        slower than stuck_speed (m/s) now."""
        tun = self.tuning
        if t >= self._crumb_t + tun.crumb_dt and self.backoff is None:
            self._crumbs.append(p.copy())
            self._crumb_t = t
        if self.spheres:
            self.spheres = [s for s in self.spheres
                            if progress < s.exit_s and t - s.created <= tun.virtual_ttl]
        m = self._mark
        if (m is None or progress > m[1] + tun.stuck_progress or t < m[0]
                or norm3(p - m[2]) > self.stuck_radius):
            self._mark = (t, progress, p.copy())
            return False
        return t - m[0] >= tun.stuck_time and self.backoff is None and speed < self.stuck_speed

    def trap(self, t: float, p: np.ndarray, sphere: tuple[np.ndarray, float],
             exit_s: float) -> None:
        """Start the escape from `sphere` (centre, R~): back off first if inside it."""
        s = Sphere(np.asarray(sphere[0], float), float(sphere[1]), float(exit_s), float(t))
        self.spheres = (self.spheres + [s])[-self.tuning.max_virtual:]
        self.traps += 1
        self._mark = None
        if float(np.linalg.norm(p - s.centre)) < s.radius + self.tuning.backoff_clear:
            self.backoff = s
            self._crumb_reached = float(t)

    def backoff_target(self, t: float, p: np.ndarray) -> np.ndarray | None:
        """Next breadcrumb to fly back to (m), or None when the back-off is over."""
        s = self.backoff
        if s is None:
            return None
        if float(np.linalg.norm(p - s.centre)) >= s.radius + self.tuning.backoff_clear:
            self.backoff = None
            self._mark = None
            return None
        if t - self._crumb_reached > self.tuning.backoff_stall:  # cannot get back: give up this escape
            self.spheres = [x for x in self.spheres if x is not s]
            self.backoff = None
            self._mark = None
            return None
        while self._crumbs and float(np.linalg.norm(self._crumbs[-1] - p)) < 1.0:
            self._crumbs.pop()
            self._crumb_reached = float(t)
        if not self._crumbs:  # back at the oldest breadcrumb: go around from here
            self.backoff = None
            self._mark = None
            return None
        return self._crumbs[-1]

    def reset(self) -> None:
        """Restart the stuck timer (a trap that could not be handled)."""
        self._mark = None

    def active(self, exclude_backoff: bool = True) -> list[Sphere]:
        """Virtual spheres to treat as obstacles (the one being backed out of excluded)."""
        if not self.spheres:
            return []
        return [s for s in self.spheres if not (exclude_backoff and s is self.backoff)]
