"""Routes that come back, holds and leg speeds, flown in the simulator by the VOSC planner:
each judged by its waypoints passed in order and the goal reached after them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vosc_mission.mission import load_mission, parse_mission
from vosc_mission.sim.simulator import run_simulation

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = "vehicle: {max_speed: 3.0, max_accel: 3.0, body_radius: 0.3, sensing_range: 10.0}\n"


def mission(route: str, extra: str = ""):
    return parse_mission(f"name: route test\nframe: local_enu\n{VEHICLE}route: {route}\n{extra}")


def route_length(route: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())


def assert_flown_in_order(summary, route: np.ndarray) -> list[float]:
    """Every waypoint passed, at increasing times, the goal last; the route's length flown."""
    wps = summary.waypoints
    assert [w["index"] for w in wps] == list(range(len(route)))
    assert [w["status"] for w in wps] == ["passed"] * len(route), wps
    times = [w["t_s"] for w in wps]
    assert times == sorted(times) and times[0] == 0.0
    assert len(set(times[1:])) == len(times) - 1  # one after the other, not all at once
    assert summary.success and summary.end_reason == "goal"
    assert summary.flight_time_s == pytest.approx(times[-1])
    assert summary.path_length_m > 0.95 * route_length(route)
    return times


CASES = {
    "out_and_back": "[[0, 0, 5], [40, 0, 5], [0, 0, 5]]",
    "closed_loop": "[[0, 0, 5], [20, 0, 5], [20, 20, 5], [0, 20, 5], [0, 0, 5]]",
    "figure_eight": "[[0, 0, 5], [10, 10, 5], [20, 0, 5], [10, -10, 5], [0, 0, 5],"
                    " [-10, 10, 5], [-20, 0, 5], [-10, -10, 5], [0, 0, 5]]",
    "loop_twice": "[[0, 0, 5], [10, 0, 5], [10, 10, 5], [0, 10, 5], [0, 0, 5],"
                  " [10, 0, 5], [10, 10, 5], [0, 10, 5], [0, 0, 5]]",
    "hairpin": "[[0, 0, 5], [20, 0, 5], [20, 1, 5], [0, 1, 5]]",
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_routes_that_come_back_are_flown_in_full(name: str) -> None:
    m = mission(CASES[name])
    s = run_simulation(m, "vosc")
    assert_flown_in_order(s, np.asarray(m.route))


def test_hairpin_with_a_push_toward_the_other_leg_stays_on_its_leg() -> None:
    """A static obstacle just beside the outbound leg pushes the vehicle toward the return
    leg 1 m away: progress must stay on the outbound leg, so the turn is still flown."""
    m = mission(CASES["hairpin"], "obstacles:\n  - {id: post, position: [10, -0.9, 5], "
                "radius: 0.4}\n")
    s = run_simulation(m, "vosc")
    times = assert_flown_in_order(s, np.asarray(m.route))
    assert not s.contact
    assert times[1] > 5.0  # the far end, at 20 m, is reached after flying there


def test_hold_hovers_at_the_waypoint(tmp_path: Path) -> None:
    hold = mission("[[0, 0, 5], {position: [15, 0, 5], hold_s: 3}, [30, 0, 5]]")
    plain = mission("[[0, 0, 5], [15, 0, 5], [30, 0, 5]]")
    s = run_simulation(hold, "vosc", out_dir=tmp_path)
    times = assert_flown_in_order(s, np.asarray(hold.route))
    base = run_simulation(plain, "vosc")
    assert s.flight_time_s > base.flight_time_s + 3.0  # the hold, and the stop around it
    rows = np.genfromtxt(tmp_path / "trajectory.csv", delimiter=",", names=True,
                         dtype=None, encoding=None)
    speed = np.hypot(rows["vx"], rows["vy"])
    hovering = (np.abs(rows["x"] - 15.0) < 0.3) & (speed < 0.3)
    assert hovering.sum() * 0.02 >= 3.0
    assert times[1] <= rows["t"][hovering][0]  # passed on arrival, then the hover
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [w["status"] for w in summary["waypoints"]] == ["passed"] * 3


def test_leg_speed_is_flown() -> None:
    m = mission("[[0, 0, 5], {position: [15, 0, 5], speed: 1.0}, [30, 0, 5]]")
    s = run_simulation(m, "vosc")
    times = assert_flown_in_order(s, np.asarray(m.route))
    assert times[2] - times[1] > 14.0 / 1.0 * 0.95  # 15 m at 1 m/s (minus the radii)
    assert times[1] < 7.0  # the first leg at cruise speed


def test_a_missed_waypoint_is_reported_with_its_closest_distance() -> None:
    """A static obstacle on a waypoint (allowed: it is not inside the obstacle's own
    radius + body) with a tight acceptance radius: missed, the goal still reached."""
    m = mission("[[0, 0, 5], {position: [15, 0, 5], acceptance_radius: 0.1}, [30, 0, 5]]",
                "obstacles:\n  - {id: post, position: [15, 0.8, 5], radius: 0.45}\n")
    s = run_simulation(m, "vosc")
    w = s.waypoints[1]
    assert w["status"] == "missed" and w["t_s"] is None and w["closest_m"] > 0.1
    assert s.waypoints[2]["status"] == "passed" and s.reached_goal


def test_shipped_out_and_back_example() -> None:
    m = load_mission(ROOT / "missions" / "cases" / "out_and_back.yaml")
    assert np.array_equal(m.route[0], m.route[-1])
    s = run_simulation(m, "vosc")
    assert_flown_in_order(s, np.asarray(m.route))
    assert not s.contact
