"""The planners plan inside the box the setpoint step keeps the vehicle in (core.fence):
the route clipped into it, VOSC's local splines kept in it, and the room flown without
the stall the floor used to cause."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from vosc_mission.core.fence import FLOOR_MARGIN_M, keep_in_box, outside_box
from vosc_mission.core.local_trajectory import local_bspline
from vosc_mission.core.types import Obstacles
from vosc_mission.mission import load_mission
from vosc_mission.planners import make_planner
from vosc_mission.sim.bench import _random_variant
from vosc_mission.sim.simulator import run_simulation

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
ROOM = MISSIONS / "paper_random_indoor.yaml"


def test_outside_box_known_answers():
    box = (np.zeros(3), np.array([10.0, 10.0, 3.0]))
    assert outside_box(np.array([[5.0, 5.0, 1.0]]), box) == 0.0
    assert outside_box(np.array([[5.0, 5.0, 1.0], [-3.0, 5.0, 7.0]]), box) == pytest.approx(5.0)
    assert outside_box(np.array([11.0, 5.0, 1.0]), box) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["vosc", "bspline", "dwa"])
def test_every_planner_flies_the_route_inside_the_keep_in_box(name):
    mission = load_mission(ROOM)
    lo, hi = keep_in_box(mission.geofence, mission.vehicle.body_radius)
    assert mission.route[0][2] < lo[2]  # the room's route starts on the ground
    planner = make_planner(name, mission)
    # DWA samples its route (RouteGuide); the others keep it
    route = planner._guide._points if name == "dwa" else np.asarray(planner.route)
    assert np.all(route >= lo - 1e-12) and np.all(route <= hi + 1e-12)
    assert route[0][2] == pytest.approx(mission.geofence[0][2] + mission.vehicle.body_radius
                                        + FLOOR_MARGIN_M)
    free = make_planner(name, dataclasses.replace(mission, geofence=None))
    start = free._guide._points[0] if name == "dwa" else free.route[0]
    np.testing.assert_allclose(start, mission.route[0])


def test_a_local_spline_out_of_the_box_is_refused():
    mission = load_mission(ROOM)
    planner = make_planner("vosc", mission)
    lo, _ = keep_in_box(mission.geofence, mission.vehicle.body_radius)
    p = np.array([3.0, 3.0, lo[2] + 0.1])
    dips = local_bspline(p, np.array([1.0, 1.0, -1.0]), np.array([4.0, 4.0, lo[2] - 0.4]),
                         np.array([5.0, 5.0, lo[2] + 0.1]), np.array([1.0, 1.0, 0.0]), 2.0, 4.0)
    level = local_bspline(p, np.array([1.0, 1.0, 0.0]), np.array([4.0, 4.0, lo[2] + 0.3]),
                          np.array([5.0, 5.0, lo[2] + 0.3]), np.array([1.0, 1.0, 0.0]), 2.0, 4.0)
    far = np.array([[8.0, 8.0, 2.0]])  # one obstacle well clear of both splines
    obs = Obstacles(("o",), far, np.zeros((1, 3)), np.array([0.2]))
    cones = planner._cones_for(p, np.array([1.0, 1.0, 0.0]), obs, 15.0)
    below = planner._local_gap(p, (dips, dips.goal, 0.0), far, cones)
    inside = planner._local_gap(p, (level, level.goal, 0.0), far, cones)
    assert below < 0.0
    assert below == pytest.approx(-outside_box(dips.position(np.linspace(0, dips.duration, 41)),
                                               planner._keep_in))
    assert inside > 1.0  # inside the box: the obstacle's gap


def test_the_dense_room_is_flown_without_stalling_on_the_kept_floor():
    """Known case (vosc bench paper, dense room, 16 obstacles, seed 2): the local spline
    dived under an obstacle, the setpoint step kept the body above the floor, and the
    vehicle hovered on the kept floor for 5 s (13.8 s against DWA's 6.7 s)."""
    mission = _random_variant(load_mission(ROOM), 16, 2, tag="dense")
    s = run_simulation(mission, "vosc", out_dir=None, seed=2, mcap=False)
    assert s.success
    assert s.flight_time_s < 10.0
