"""Foxglove scene messages: orientations, the cone tangent to the inflated sphere, the
recorder's rate and its paths (global once, local on each change), on known answers."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.mcapcheck import read_mcap
from vosc_mission.core.types import Obstacles, PlannerParams, VehicleLimits
from vosc_mission.mission import load_mission
from vosc_mission.sim.simulator import run_simulation
from vosc_mission.viz import scene_msgs as sm
from vosc_mission.viz.recorder import SceneRecorder

ROOT = Path(__file__).resolve().parents[2]
vec = st.lists(st.floats(-100, 100), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 1e-3)


def _rotate(q: dict, v: np.ndarray) -> np.ndarray:
    u, w = np.array([q["x"], q["y"], q["z"]]), q["w"]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@given(vec)
def test_arrow_and_cone_orientations_turn_their_axis_onto_the_direction(d: list) -> None:
    d = np.array(d)
    u = d / np.linalg.norm(d)
    qx, qz = sm.quat_x_to(d), sm.quat_z_to(d)
    for q in (qx, qz):
        assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1) < 1e-5  # 6 decimals
    assert np.allclose(_rotate(qx, np.array([1.0, 0, 0])), u, atol=1e-5)
    assert np.allclose(_rotate(qz, np.array([0, 0, 1.0])), u, atol=1e-5)
    batch = sm.quats_x_to(d[None])[0]  # the vectorised form, as the obstacles' arrows use
    assert np.allclose(batch, [qx["x"], qx["y"], qx["z"], qx["w"]], atol=1e-5)


def test_opposite_directions_are_half_turns() -> None:
    assert np.allclose(_rotate(sm.quat_x_to(np.array([-2.0, 0, 0])), np.array([1.0, 0, 0])),
                       [-1, 0, 0])
    assert np.allclose(_rotate(sm.quat_z_to(np.array([0, 0, -3.0])), np.array([0, 0, 1.0])),
                       [0, 0, -1])


def test_an_arrow_shorter_than_a_centimetre_is_left_out() -> None:
    assert sm.arrow([0, 0, 0], np.array([0.001, 0, 0]), sm.FLOWN) is None
    a = sm.arrow([1, 2, 3], np.array([0, 3.0, 0]), sm.FLOWN)
    assert abs(a["shaft_length"] + a["head_length"] - 3.0) < 1e-12


@given(st.floats(0.5, 20.0), st.floats(0.05, 0.95))
def test_the_cone_touches_the_sphere_it_is_the_cone_of(d: float, share: float) -> None:
    """Apex at the origin, sphere of radius r at distance d on +y: the cone's base circle
    (its far end, where the tangents touch) lies on the sphere."""
    r = share * d
    alpha, length = math.asin(r / d), (d * d - r * r) / d
    c = sm.cone(np.zeros(3), np.array([0, 1.0, 0]), alpha, length, sm.CONE)
    assert c["top_scale"] == 0.0 and c["bottom_scale"] == 1.0
    centre = np.array([c["pose"]["position"][k] for k in "xyz"])
    axis_up = _rotate(c["pose"]["orientation"], np.array([0, 0, 1.0]))
    apex = centre + axis_up * c["size"]["z"] / 2  # top_scale 0: the apex is at +z
    assert np.allclose(apex, 0.0, atol=1e-3)  # 0.1 mm and 6-decimal quaternions
    base_centre = centre - axis_up * c["size"]["z"] / 2
    rim = base_centre + np.array([c["size"]["x"] / 2, 0, 0])  # a point of the base circle
    assert abs(np.linalg.norm(rim - [0, d, 0]) - r) < 2e-3


def test_the_schema_names_every_field_the_messages_carry() -> None:
    schema = json.loads(sm.SCENE_UPDATE_SCHEMA)
    ent_props = schema["properties"]["entities"]["items"]["properties"]
    e = sm.entity(1.5, "x", {"k": 1}, spheres=[sm.sphere([0, 0, 0], 1.0, sm.OBSTACLE)],
                  lines=[sm.line_strip(np.zeros((2, 3)), sm.GLOBAL)])
    assert set(e) <= set(ent_props) and {"spheres", "lines", "id", "timestamp"} <= set(e)
    assert "arrows" not in e  # an empty kind is left out
    assert set(e["spheres"][0]) == set(ent_props["spheres"]["items"]["properties"])
    assert set(e["lines"][0]) == set(ent_props["lines"]["items"]["properties"])
    assert e["timestamp"] == {"sec": 1, "nsec": 500_000_000}


class _Planner:
    """A planner's visible state: a global trajectory and a local one that comes and goes."""

    def __init__(self) -> None:
        self.trajectory = SimpleNamespace(duration=10.0, arc_length=20.0,
                                          position=lambda t: np.stack([2 * t, 0 * t, 0 * t], 1))
        self._local = None


def test_recorder_rate_and_paths_only_when_they_change() -> None:
    out: list[tuple[str, float, dict]] = []
    rec = SceneRecorder(VehicleLimits(4.0, 4.0, 0.3, 15.0), PlannerParams(),
                        lambda *m: out.append(m))
    planner = _Planner()
    obs = Obstacles(("a",), np.array([[10.0, 0, 0]]), np.array([[-1.0, 0, 0]]),
                    np.array([1.0]))
    locals_made = 0
    for k in range(250):  # 5 s at 50 Hz
        t = 0.02 * k
        if k in (40, 100):
            planner._local = SimpleNamespace(pos=np.zeros((50, 3)), duration=2.0)
            locals_made += 1
        if k == 150:
            planner._local = None
        rec.on_cycle(100.0 + t, t, np.array([2 * t, 0, 0]), np.array([2.0, 0, 0]),
                     np.array([2.0, 0, 0]), obs, planner)
    topics = [m[0] for m in out]
    assert topics.count("/scene") == topics.count("/planner/cones") == 50
    assert topics.count("/scene/global") == 1
    local = [m[2] for m in out if m[0] == "/scene/local"]
    assert [len(u["entities"]) for u in local] == [1] * locals_made + [0]
    assert local[-1]["deletions"][0]["id"] == "local"
    # head-on at 3 m/s closing: the obstacle's cone holds the flown velocity from the start
    first = next(m[2] for m in out if m[0] == "/planner/cones")
    assert [c["id"] for c in first["cones"]] == ["a"] and first["cones"][0]["by"] == "both"
    r = 1.0 + 0.25 * 1.0 + 0.3 + PlannerParams().margin  # radius + SURPRISE x speed + body + margin
    assert abs(first["cones"][0]["radius"] - r) < 1e-9
    assert abs(first["cones"][0]["half_angle_deg"] - math.degrees(math.asin(r / 10.0))) < 1e-3


def test_a_simulated_avoidance_logs_its_cones_and_each_local_trajectory(tmp_path: Path) -> None:
    summary = run_simulation(load_mission(ROOT / "missions" / "cases" / "head_on.yaml"), "vosc",
                             out_dir=tmp_path)
    m = read_mcap(tmp_path / "flight.mcap")
    made = [u for u in m["messages"]["/scene/local"] if u["entities"]]
    assert len(made) == summary.replans > 0
    with_cones = [c for c in m["messages"]["/planner/cones"] if c["cones"]]
    assert with_cones, "a head-on encounter without a threatening cone"
    decisions = dict(zip(m["log_times"]["/planner/decision"], m["messages"]["/planner/decision"],
                         strict=True))
    times = dict(zip(map(id, m["messages"]["/planner/cones"]), m["log_times"]["/planner/cones"],
                     strict=True))
    modes = {decisions[times[id(c)]]["mode"] for c in with_cones}
    assert "avoid" in modes


def test_the_scene_picture_reads_the_scene_channels(tmp_path: Path) -> None:
    from vosc_mission.scene import read_scene, render_scene

    mission = load_mission(ROOT / "missions" / "cases" / "head_on.yaml")
    summary = run_simulation(mission, "vosc", out_dir=tmp_path)
    log = read_scene(tmp_path / "flight.mcap")
    assert np.allclose(log.global_path[0], mission.route[0], atol=1e-3)
    assert np.allclose(log.global_path[-1], mission.route[-1], atol=1e-3)
    assert sum(p is not None for _, p in log.local_paths) == summary.replans
    t_cone = next(t for t, cones in log.cones if cones)
    assert all(big[oid] > 0 for _, big in log.inflated for oid in big)
    out = render_scene(tmp_path / "flight.mcap", tmp_path / "s.png", at_s=t_cone,
                       route=mission.route, zoom_m=10.0)
    assert out.stat().st_size > 10_000


def test_a_failing_scene_stops_itself_and_says_so() -> None:
    out: list[tuple[str, float, dict]] = []
    rec = SceneRecorder(VehicleLimits(4.0, 4.0, 0.3, 15.0), PlannerParams(),
                        lambda *m: out.append(m))
    planner = _Planner()
    planner.trajectory = SimpleNamespace(duration=1.0, position=lambda t: 1 / 0)
    for k in range(5):
        rec.on_cycle(float(k), float(k), np.zeros(3), np.zeros(3), np.zeros(3),
                     Obstacles.empty(), planner)
    assert rec.failed is not None and rec.failed.startswith("ZeroDivisionError")
    assert [m[0] for m in out] == ["/events"] and out[0][2]["event"] == "scene_failed"


def test_nearly_opposite_directions_keep_their_small_offset() -> None:
    """A direction a hair off -z (found by hypothesis in CI) is not snapped to exact -z."""
    d = np.array([0.0, 0.0012, -27.0])
    u = d / np.linalg.norm(d)
    assert np.allclose(_rotate(sm.quat_z_to(d), np.array([0, 0, 1.0])), u, atol=1e-5)
    assert np.allclose(_rotate(sm.quat_x_to(-np.array([27.0, 0.0012, 0])),
                               np.array([1.0, 0, 0])),
                       -np.array([27.0, 0.0012, 0]) / np.linalg.norm([27.0, 0.0012, 0]),
                       atol=1e-5)


def test_a_flight_records_its_scene_at_the_lower_rate_unless_a_live_view_serves(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from vosc_mission.viz import live, recorder

    monkeypatch.setattr(live, "_active", None)
    assert recorder.flight_scene_hz() == recorder.RECORD_HZ < recorder.SCENE_HZ
    monkeypatch.setattr(live, "_active", object())
    assert recorder.flight_scene_hz() == recorder.SCENE_HZ
