"""The planner's tuning tree (core.tuning): every leaf reachable from the mission's
`planner:` section, range-checked from its field metadata, written back by dump_mission,
and the planner flies with what the tree says."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from vosc_mission.core.planner import VoscPlanner
from vosc_mission.core.tuning import get_path, leaves, replace_path
from vosc_mission.core.types import Obstacles, PlannerParams, VehicleLimits
from vosc_mission.mission import MissionError, dump_mission, mission_from_dict, parse_mission

BASE = {
    "name": "tuning", "frame": "local_enu",
    "vehicle": {"max_speed": 5.0, "max_accel": 5.0, "body_radius": 0.3, "sensing_range": 15.0},
    "route": [[0, 0, 5], [40, 0, 5]],
}
LEAVES = leaves(PlannerParams)


def _nested(path: str, value) -> dict:
    out: dict = value
    for name in reversed(path.split(".")):
        out = {name: out}
    return out


def _changed(f: dataclasses.Field, t: type):
    """A valid value other than the default for a leaf of type t."""
    if t is bool:
        return not f.default
    b = f.metadata["bounds"]
    if f.default is None:
        return 2.0
    lo = b.get("gt", b.get("ge", 0.0))
    hi = b.get("le", b.get("lt", 10.0 * (abs(f.default) + 1.0)))
    x = 0.5 * (lo + hi) if f.default != 0.5 * (lo + hi) else 0.25 * (3 * lo + hi)
    return int(x) if t is int else float(x)


def test_the_tree_has_the_planner_tuning() -> None:
    names = {k for k, _, _ in LEAVES}
    for k in ("replan.period", "avoid.latency", "avoid.buffer", "avoid.surprise",
              "avoid.commit", "avoid.spare", "replan.drift_limit", "approach.final_time",
              "avoid.min_safe_speed", "escape.backoff_speed", "escape.stuck_time",
              "tracking.gain", "avoid.sensing_limit", "escape.enabled"):
        assert k in names
    for _, f, _t in LEAVES:  # every leaf documents itself
        assert f.metadata["doc"] and "unit" in f.metadata


@pytest.mark.parametrize("path,field,t", LEAVES, ids=[k for k, _, _ in LEAVES])
def test_every_leaf_is_read_from_yaml_and_dumped_back(path, field, t) -> None:
    value = _changed(field, t)
    doc = copy.deepcopy(BASE)
    doc["planner"] = _nested(path, value)
    m = mission_from_dict(doc, "m.yaml")
    assert get_path(m.planner, path) == value
    others = [k for k, _, _ in LEAVES if k != path]
    assert all(get_path(m.planner, k) == get_path(PlannerParams(), k) for k in others)
    back = parse_mission(dump_mission(m), "back.yaml")
    assert back == m and get_path(back.planner, path) == value


@pytest.mark.parametrize("planner,where", [
    ({"avoid": {"bufer": 0.2}}, "planner.avoid.bufer"),
    ({"avoid": {"buffer": -1.0}}, "planner.avoid.buffer"),
    ({"avoid": {"sensing_limit": 1}}, "planner.avoid.sensing_limit"),
    ({"escape": {"crumbs": 2.5}}, "planner.escape.crumbs"),
    ({"replan": 3}, "planner.replan"),
    ({"tuning": {}}, "planner.tuning"),
])
def test_bad_tuning_is_one_line_naming_file_field_value(planner, where) -> None:
    doc = copy.deepcopy(BASE)
    doc["planner"] = planner
    with pytest.raises(MissionError) as exc:
        mission_from_dict(doc, "bad.yaml")
    msg = str(exc.value)
    assert msg.startswith(f"bad.yaml: {where}: ") and "\n" not in msg


def test_replace_path_changes_one_leaf() -> None:
    p = replace_path(PlannerParams(), "avoid.buffer", 0.7)
    assert p.avoid.buffer == 0.7 and p.avoid.latency == PlannerParams().avoid.latency
    assert p.replan == PlannerParams().replan


def test_the_planner_uses_the_tree() -> None:
    """The sensing-limited speed follows avoid.latency and avoid.min_safe_speed."""
    lim = VehicleLimits(15.0, 4.0, 0.2, 15.0)
    route = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    huge = Obstacles(("big",), np.array([[0.0, 40, 0]]), np.zeros((1, 3)), np.array([30.0]))
    base = PlannerParams()
    floor = replace_path(base, "avoid.min_safe_speed", 1.25)
    assert VoscPlanner(route, lim, base).safe_speed(huge) == pytest.approx(0.5)
    assert VoscPlanner(route, lim, floor).safe_speed(huge) == pytest.approx(1.25)
    slow = replace_path(base, "avoid.latency", 0.5)
    assert (VoscPlanner(route, lim, slow).safe_speed(Obstacles.empty())
            < VoscPlanner(route, lim, base).safe_speed(Obstacles.empty()))


def test_docs_list_every_field() -> None:
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "tuning.md").read_text()
    for path, _, _ in LEAVES:
        section, _, name = path.rpartition(".")
        assert f"| `{name}` |" in doc, path
        if section:
            assert f"### `planner.{section}`" in doc, path


def test_a_sweep_reaches_nested_tuning_by_dotted_path(tmp_path) -> None:
    from vosc_mission.sim.sweep import iter_tasks
    from vosc_mission.sim.sweep_spec import load_spec

    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text("planners: [vosc]\nfamilies: [{family: exp1-single-dynamic}]\n"
                         "grid: {avoid.buffer: [0.2, 0.45], replan.period: [0.25]}\n")
    spec = load_spec(spec_file)
    assert spec.params == ("avoid.buffer", "replan.period")
    got = sorted((t.mission.planner.avoid.buffer, t.mission.planner.replan.period)
                 for t in iter_tasks(spec))
    assert got == [(0.2, 0.25), (0.45, 0.25)]
    spec_file.write_text("planners: [vosc]\nfamilies: [{family: exp1-single-dynamic}]\n"
                         "grid: {avoid.buffer: [-1.0]}\n")
    with pytest.raises(MissionError) as exc:
        load_spec(spec_file)
    assert str(exc.value).startswith(f"{spec_file}: grid.avoid.buffer: ")


def test_holding_the_goal_decides_with_the_flights_tuning() -> None:
    """At the goal, an obstacle coming at the vehicle is avoided with the same decision
    as in flight: its avoid.surprise inflation changes the hold's answer."""
    lim = VehicleLimits(5.0, 5.0, 0.3, 15.0)
    route = np.array([[0.0, 0, 5], [20.0, 0, 5]])
    goal = route[-1]
    obs = Obstacles(("o",), np.array([[26.0, 0.4, 5.0]]), np.array([[-3.0, 0, 0]]),
                    np.array([1.0]))

    def hold_velocity(params: PlannerParams) -> np.ndarray:
        pl = VoscPlanner(route, lim, params)
        d = pl.plan(0.0, goal, np.zeros(3), Obstacles.empty())
        for k in range(1, 5):
            d = pl.plan(0.1 * k, goal, np.zeros(3), obs)
        assert d.mode == "done" and d.goal_reached
        return d.velocity

    base = PlannerParams()
    calm = hold_velocity(replace_path(base, "avoid.surprise", 0.0))
    wary = hold_velocity(replace_path(base, "avoid.surprise", 2.0))
    assert np.linalg.norm(hold_velocity(base)) > 0.0  # it moves out of the way
    assert not np.allclose(calm, wary)


def test_the_search_budget_is_tuning_with_the_flown_defaults() -> None:
    from vosc_mission.core.tuning import SearchTuning
    from vosc_mission.core.vosc import DEFAULT_BUDGET

    assert dataclasses.asdict(SearchTuning()) == dataclasses.asdict(DEFAULT_BUDGET)
    tuned = replace_path(PlannerParams(), "avoid.search.samples", 7)
    tuned = replace_path(tuned, "avoid.search.cascade", 3)
    route = np.array([[0.0, 0, 5], [30.0, 0, 5]])
    kp = VoscPlanner(route, VehicleLimits(4.0, 4.0, 0.2, 12.0), tuned)._kp
    assert (kp.samples, kp.cascade, kp.max_generators) == (7, 3, DEFAULT_BUDGET.max_generators)
