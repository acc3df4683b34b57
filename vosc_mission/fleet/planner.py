"""The VOSC planner of a fleet vehicle: peers are cooperative obstacles.

A peer reaches the planner with its reciprocal velocity (fleet.reciprocity): the right
apex for choosing a velocity (each vehicle takes its share), but not a prediction of
where the peer will be, since the peer turns too. The VOSC velocity filter therefore
avoids peers as it avoids any obstacle (that is the reciprocal velocity obstacle), while
the local B-spline replanning of Algorithm 1, which places an insertion point around the
*predicted* obstacle and checks the spline against that prediction, is not run while a
peer is among the threats (measured on the 16-vehicle antipodal swap: with it, one
vehicle followed a local spline for 11 s and flew 30 % farther than the straight line;
without it, 7 %). Obstacles that are not peers are replanned around as before.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from vosc_mission.core.planner import VoscPlanner
from vosc_mission.core.route import WaypointSpec
from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits
from vosc_mission.fleet.reciprocity import SHARE, TIE_SHIFT, concat, cooperative_view


class CooperativeVoscPlanner(VoscPlanner):
    """VoscPlanner (name "vosc") that knows which obstacle ids are its peers."""

    def __init__(self, route, limits: VehicleLimits, params: PlannerParams | None = None,
                 waypoints: tuple[WaypointSpec, ...] | None = None,
                 peer_ids: Iterable[str] = ()) -> None:
        super().__init__(route, limits, params, waypoints)
        self.peer_ids = frozenset(peer_ids)
        self._peers = np.zeros(0, bool)  # per obstacle of the current step: a peer?
        self.peer_replans_skipped = 0

    def plan(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> PlanDecision:
        ids = self.peer_ids
        self._peers = np.fromiter((i in ids for i in obstacles.ids), bool, len(obstacles))
        return super().plan(t, position, velocity, obstacles)

    def _replan(self, p, v, cones, av, detail) -> bool:
        """Algorithm 1's local replanning, unless a peer is a threat (module docstring).
        The cones follow the sensed obstacles in order (virtual spheres after them); if
        the planner dropped a broken track the order is unknown and nothing is replanned."""
        n = len(self._peers)
        if len(cones.threat) < n:
            return False
        if (cones.threat[:n] & self._peers).any():
            self.peer_replans_skipped += 1
            detail["peer_threat"] = 1.0
            return False
        return super()._replan(p, v, cones, av, detail)


class PeerTrackPlanner(CooperativeVoscPlanner):
    """The fleet vehicle's planner in the service: its peers arrive among the ordinary
    tracks (their ids are the peer ids), and are handed to the VOSC planner through the
    same transform as in the fleet simulator (fleet.reciprocity.cooperative_view:
    reciprocal velocity with this vehicle's `share`, the right-hand tie-break), after the
    obstacles that are not peers."""

    def __init__(self, route, limits: VehicleLimits, params: PlannerParams | None = None,
                 waypoints: tuple[WaypointSpec, ...] | None = None,
                 peer_ids: Iterable[str] = (), share: float = SHARE,
                 tie_shift: float = TIE_SHIFT) -> None:
        super().__init__(route, limits, params, waypoints, peer_ids)
        self.share = float(share)
        self.tie_shift = float(tie_shift)

    def plan(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> PlanDecision:
        peer = np.fromiter((i in self.peer_ids for i in obstacles.ids), bool, len(obstacles))
        if peer.any():
            view = cooperative_view(position, velocity, obstacles.select(peer), self.share,
                                    self.tie_shift)
            obstacles = concat(obstacles.select(~peer), view)
        return super().plan(t, position, velocity, obstacles)
