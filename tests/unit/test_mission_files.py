"""The shipped mission files: they load, round-trip, match the paper, and really threaten."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vosc_mission.mission import Mission, dump_mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted(p for p in (ROOT / "missions").rglob("*.yaml")  # fleets: test_fleet_mission
               if not p.name.startswith("fleet_"))
CASES = {p.stem: p for p in (ROOT / "missions" / "cases").glob("*.yaml")}


def straight_clearance(m: Mission, from_rest: bool, dt: float = 0.01) -> dict[str, float]:
    """Per obstacle: min surface clearance (m) to a vehicle flying the route's polyline at
    cruise speed, either at that speed from t = 0 or accelerating from rest at max_accel."""
    v = m.planner.cruise_speed or m.vehicle.max_speed
    a = m.vehicle.max_accel
    legs = np.linalg.norm(np.diff(m.route, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(legs)])
    t = np.arange(0.0, cum[-1] / v + v / a + 1.0, dt)
    if from_rest:
        s = np.where(t < v / a, 0.5 * a * t**2, 0.5 * v * v / a + v * (t - v / a))
    else:
        s = v * t
    s = np.minimum(s, cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(legs) - 1)
    p = m.route[k] + (m.route[k + 1] - m.route[k]) * ((s - cum[k]) / legs[k])[:, None]
    w = m.world()
    obstacle_path = np.stack([w.at(float(tt)).position for tt in t])  # (T, N, 3)
    d = np.linalg.norm(obstacle_path - p[:, None, :], axis=2) - w.radius - m.vehicle.body_radius
    return dict(zip(w.ids, d.min(axis=0).tolist(), strict=True))


def test_there_are_the_expected_files() -> None:
    names = {p.relative_to(ROOT / "missions").as_posix() for p in FILES}
    assert {"paper_single_dynamic.yaml", "paper_multi_dynamic.yaml",
            "paper_random_indoor.yaml"} <= names
    assert set(CASES) >= {"head_on", "crossing", "overtaking", "from_above", "converging",
                          "static_cluster", "fast_obstacle"}


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_file_loads_and_round_trips(path: Path) -> None:
    m = load_mission(path)
    assert m.source == str(path)
    assert parse_mission(dump_mission(m)) == m
    w = m.world()
    assert len(w) == m.obstacle_count
    for arr in (w.position, w.velocity, w.radius):
        assert np.isfinite(arr).all()
    assert path.read_text().lstrip().startswith("#"), "mission files start with a comment"


def test_experiment_1_is_the_papers() -> None:
    m = load_mission(ROOT / "missions" / "paper_single_dynamic.yaml")
    np.testing.assert_array_equal(m.route, [[0, 0, 0], [100, 100, 100]])
    assert (m.vehicle.sensing_range, m.vehicle.body_radius) == (15, 0)
    # "5 m/s^2 along all three axes": a norm bound of 5 sqrt(3) (see the mission file)
    assert m.vehicle.max_accel == pytest.approx(5 * np.sqrt(3), abs=0.01)
    assert m.vehicle.max_speed == pytest.approx(5 * np.sqrt(3), abs=0.01)
    assert m.planner.margin == pytest.approx(1.3)
    spec = {o.id: (o.position.tolist(), o.velocity.tolist(), o.radius) for o in m.obstacles}
    assert sorted(spec.values()) == sorted([
        ([10, 10, 20], [1, 1, 0], 5), ([40, 40, 40], [0, 0, 0], 7),
        ([70, 70, 70], [0, 0, 0], 5), ([80, 80, 80], [0, 0, 0], 7)])
    # Known answer: flying (5,5,5) m/s the dynamic obstacle reaches the 15 m sensing range
    # at t = 1.316 s (the paper's detection time).
    dyn = next(o for o in m.obstacles if not o.static)
    t = np.linspace(0, 3, 300001)
    d = np.linalg.norm(dyn.position + np.outer(t, dyn.velocity) - np.outer(t, [5, 5, 5]), axis=1)
    first = t[np.argmax(d <= m.vehicle.sensing_range)]
    assert first == pytest.approx(1.316, abs=5e-4)


def test_experiment_2_obstacles_each_threaten_the_straight_route() -> None:
    m = load_mission(ROOT / "missions" / "paper_multi_dynamic.yaml")
    np.testing.assert_array_equal(m.route, [[0, 0, 0], [100, 100, 20]])
    assert (m.vehicle.max_speed, m.vehicle.sensing_range, m.planner.cruise_speed) == (10, 15, 5)
    dynamic = [o for o in m.obstacles if not o.static]
    assert len(dynamic) == len(m.obstacles) == 2
    for from_rest in (False, True):
        clearance = straight_clearance(m, from_rest)
        assert all(c < -0.5 for c in clearance.values()), clearance  # well inside, not grazing
    for o in m.obstacles:  # not seen at t = 0
        assert np.linalg.norm(o.position - m.start) > m.vehicle.sensing_range


def test_experiment_3_is_the_papers_setting_and_its_seed_threatens() -> None:
    m = load_mission(ROOT / "missions" / "paper_random_indoor.yaml")
    np.testing.assert_array_equal(m.route, [[0.5, 0.5, 0.1], [9.5, 9.5, 1.0]])
    v = m.vehicle
    assert (v.max_speed, v.sensing_range, v.max_accel, v.body_radius) == (2, 2, 6, 0.2)
    r = m.random_obstacles
    assert r is not None and r.radius == 0.4 and 2 <= r.count <= 8
    np.testing.assert_array_equal(np.stack([r.lower, r.upper]), [[0, 0, 0], [10, 10, 3]])
    for from_rest in (False, True):
        assert min(straight_clearance(m, from_rest).values()) < 0


@pytest.mark.parametrize("name", sorted(CASES))
def test_case_threatens_the_straight_route(name: str) -> None:
    m = load_mission(CASES[name])
    for from_rest in (False, True):
        clearance = straight_clearance(m, from_rest)
        assert min(clearance.values()) < -0.5, (from_rest, clearance)


def test_case_geometry_is_what_the_name_says() -> None:
    def one(name: str) -> tuple[Mission, np.ndarray, np.ndarray]:
        m = load_mission(CASES[name])
        return m, m.obstacles[0].position, m.obstacles[0].velocity

    direction = np.array([1.0, 0, 0])  # all cases fly along +x
    m, p, v = one("head_on")
    rel = m.vehicle.max_speed * direction - v
    los = p - m.start
    assert np.linalg.norm(np.cross(rel, los)) == pytest.approx(0.0)  # on the cone axis
    m, p, v = one("overtaking")
    assert 0 < v @ direction < m.vehicle.max_speed and (p - m.start) @ direction > 0
    m, p, v = one("from_above")
    assert v[2] < 0 and p[2] > m.start[2] + 10
    m, p, v = one("fast_obstacle")
    assert np.linalg.norm(v) > m.vehicle.max_speed
    m, _, v = one("crossing")
    assert abs(v @ direction) < 1e-9 and np.linalg.norm(v) > 0
    m = load_mission(CASES["converging"])
    assert len(m.obstacles) >= 4
    for from_rest in (False, True):  # every one of them alone would hit
        assert all(c < 0 for c in straight_clearance(m, from_rest).values())
    m = load_mission(CASES["static_cluster"])
    assert all(o.static for o in m.obstacles) and len(m.obstacles) >= 5
    # hard but passable: a parallel straight corridor clears every sphere
    centres = np.array([o.position for o in m.obstacles])
    reach = np.array([o.radius for o in m.obstacles]) + m.vehicle.body_radius + m.planner.margin
    x = np.linspace(0.0, 100.0, 5001)
    for y, z in ((8.0, 10.0), (-8.0, 10.0), (0.0, 19.5)):
        line = np.stack([x, np.full_like(x, y), np.full_like(x, z)], axis=1)
        gap = np.linalg.norm(line[:, None, :] - centres[None], axis=2) - reach
        assert gap.min() > 0.3, (y, z, gap.min())
