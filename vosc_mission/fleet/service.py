"""One fleet vehicle as `vosc fly-mission --vehicle ID` flies it: its mission, its peers,
its planner, and its link in the fleet's shared frame.

The shared frame is the fleet mission's local ENU (one origin for every vehicle). A
vehicle whose local origin is elsewhere (PX4's EKF origin at its own home) is given that
origin's position in the shared frame (`origin`, ENU m): every position read from the
autopilot is moved by it (`SharedFrameLink`), so the route, the tracks, the published
state and the logs are all in the shared frame. Velocities, accelerations and covariances
do not change under that translation, and PX4's takeoff is a relative climb, so nothing
sent to the autopilot needs converting. On the mock every vehicle's local origin is the
shared origin (`origin` = 0, the default) unless it runs with `--vehicle-origins home`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vosc_mission.core.frames import enu_to_ned
from vosc_mission.core.types import Planner
from vosc_mission.fleet.mission import FleetMission
from vosc_mission.fleet.planner import PeerTrackPlanner
from vosc_mission.mission import Mission, MissionError
from vosc_mission.vehicle.link import VehicleLink, VehicleState


@dataclass(frozen=True)
class FleetRole:
    """What one service of a fleet flies: vehicle `id`'s mission, its peers' ids and its
    share of the avoidance of each peer."""

    id: str
    mission: Mission
    peer_ids: tuple[str, ...]
    share: float
    body_radius: float


def pick_vehicle(fleet: FleetMission, vehicle_id: str) -> FleetRole:
    """The role of `vehicle_id` in `fleet`; MissionError (one line with the file and the
    ids) when the fleet has no such vehicle."""
    ids = fleet.ids
    if vehicle_id not in ids:
        raise MissionError(fleet.source, "--vehicle",
                           f"no vehicle {vehicle_id!r} in this fleet (ids: {', '.join(ids)})")
    own = fleet.vehicles[ids.index(vehicle_id)].mission
    return FleetRole(vehicle_id, own, tuple(i for i in ids if i != vehicle_id), fleet.share,
                     float(own.vehicle.body_radius))


def role_planner(name: str, mission: Mission, role: FleetRole) -> Planner:
    """The planner `name` for the role's vehicle flying `mission` (its own, or refitted to
    PX4's limits): "vosc" takes the peers through the reciprocal transform
    (PeerTrackPlanner); any other registry planner sees them as plain obstacles, as the
    fleet simulator's non-reciprocal planners do."""
    if name == "vosc":
        return PeerTrackPlanner(mission.route, mission.vehicle, mission.planner,
                                mission.waypoints, role.peer_ids, role.share)
    from vosc_mission.planners import make_planner

    return make_planner(name, mission)


class SharedFrameLink:
    """A VehicleLink whose positions are in the fleet's shared frame: the autopilot's
    local position plus `origin` (its local origin in the shared frame, ENU m). Every
    other call goes to the wrapped link unchanged."""

    def __init__(self, link: VehicleLink, origin_enu: np.ndarray) -> None:
        self._link = link
        self._origin_ned = enu_to_ned(np.asarray(origin_enu, float).reshape(3))

    def state(self) -> VehicleState:
        st = self._link.state()
        return dataclasses.replace(st, position_ned=st.position_ned + self._origin_ned)

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        await self._link.wait_ready(timeout_s)
        return self.state()

    def __getattr__(self, name: str):
        return getattr(self._link, name)
