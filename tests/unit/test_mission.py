"""Mission loader: every error class names the field, round trip, world generator, CLI."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

import vosc_mission.mission_yaml as mission_module
from vosc_mission.cli import app
from vosc_mission.mission import (
    MAX_FILE_BYTES,
    Mission,
    MissionError,
    dump_mission,
    load_mission,
    mission_from_dict,
    parse_mission,
)

BASE: dict[str, Any] = {
    "name": "base",
    "frame": "local_enu",
    "vehicle": {"max_speed": 5.0, "max_accel": 5.0, "body_radius": 0.3, "sensing_range": 15.0},
    "route": [[0, 0, 10], [50, 0, 10], [100, 0, 10]],
    "obstacles": [
        {"id": "a", "position": [30, 5, 10], "velocity": [0, -1, 0], "radius": 2.0},
        {"id": "b", "position": [70, -5, 10], "radius": 3.0},
    ],
    "random_obstacles": {
        "count": 5, "seed": 3, "bounds": {"min": [0, -10, 0], "max": [100, 10, 20]},
        "radius": 1.0, "speed": [0.5, 2.0],
    },
    "planner": {"risk": 0.05, "margin": 0.2, "expansion": 1.5, "spacing": 5.0,
                "cruise_speed": 4.0, "horizon": 10.0, "goal_tolerance": 0.3},
    "perception": {"position_noise": 0.1, "rate": 20.0},
    "geofence": {"min": [-10, -20, 0], "max": [110, 20, 30]},
    "yaw": 90,
}


def _apply(doc: dict[str, Any], path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    """Copy of doc with doc[path] = value (DELETE removes the key)."""
    out = copy.deepcopy(doc)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


DELETE = object()

# (path to change, new value, field named in the error, a word of the message)
BAD: list[tuple[tuple[Any, ...], Any, str, str]] = [
    # missing fields
    (("name",), DELETE, "name", "missing"),
    (("frame",), DELETE, "frame", "missing"),
    (("vehicle",), DELETE, "vehicle", "missing"),
    (("route",), DELETE, "route", "missing"),
    (("vehicle", "max_speed"), DELETE, "vehicle.max_speed", "missing"),
    (("vehicle", "body_radius"), DELETE, "vehicle.body_radius", "missing"),
    (("obstacles", 0, "radius"), DELETE, "obstacles[0].radius", "missing"),
    (("random_obstacles", "bounds"), DELETE, "random_obstacles.bounds", "missing"),
    # unknown / misspelt keys (closest suggested)
    (("vehicle", "max_sped"), 5.0, "vehicle.max_sped", "did you mean 'max_speed'"),
    (("obstacle",), [], "obstacle", "did you mean 'obstacles'"),
    (("planner", "horizn"), 3.0, "planner.horizn", "did you mean 'horizon'"),
    (("obstacles", 1, "velocty"), [0, 0, 0], "obstacles[1].velocty", "did you mean 'velocity'"),
    (("zzz",), 1, "zzz", "unknown key"),
    # wrong types (bool is not a number, strings are not numbers)
    (("vehicle", "max_speed"), True, "vehicle.max_speed", "must be a number"),
    (("vehicle", "max_speed"), "5", "vehicle.max_speed", "must be a number"),
    (("vehicle", "max_accel"), None, "vehicle.max_accel", "must be a number"),
    (("vehicle",), [1, 2], "vehicle", "must be a mapping"),
    (("route",), "0,0,0", "route", "must be a list"),
    (("obstacles",), {"id": "a"}, "obstacles", "must be a list"),
    (("obstacles", 0), "a", "obstacles[0]", "must be a mapping"),
    (("obstacles", 0, "id"), ["a"], "obstacles[0].id", "must be a string"),
    (("random_obstacles", "count"), 2.5, "random_obstacles.count", "integer"),
    (("random_obstacles", "count"), True, "random_obstacles.count", "integer"),
    (("random_obstacles", "speed"), 1.0, "random_obstacles.speed", "[min, max]"),
    (("name",), 7, "name", "must be a string"),
    (("name",), "", "name", "letters"),
    (("name",), "bad\nname", "name", "letters"),
    # non-finite
    (("vehicle", "sensing_range"), math.nan, "vehicle.sensing_range", "finite"),
    (("vehicle", "max_speed"), math.inf, "vehicle.max_speed", "finite"),
    (("route", 1, 2), -math.inf, "route[1][2]", "finite"),
    (("obstacles", 0, "velocity", 0), math.nan, "obstacles[0].velocity[0]", "finite"),
    (("planner", "risk"), math.nan, "planner.risk", "finite"),
    # wrong number of coordinates
    (("route", 0), [0, 0], "route[0]", "3 coordinates"),
    (("route", 2), [0, 0, 0, 0], "route[2]", "3 coordinates"),
    (("obstacles", 1, "position"), [1], "obstacles[1].position", "3 coordinates"),
    (("obstacles", 0, "velocity"), [], "obstacles[0].velocity", "3 coordinates"),
    (("geofence", "min"), [0, 0], "geofence.min", "3 coordinates"),
    (("route", 1), 5, "route[1]", "list of 3"),
    # non-physical values
    (("vehicle", "max_speed"), 0, "vehicle.max_speed", "> 0"),
    (("vehicle", "max_speed"), -1, "vehicle.max_speed", "> 0"),
    (("vehicle", "max_accel"), 0.0, "vehicle.max_accel", "> 0"),
    (("vehicle", "sensing_range"), -15, "vehicle.sensing_range", "> 0"),
    (("vehicle", "body_radius"), -0.1, "vehicle.body_radius", ">= 0"),
    (("obstacles", 1, "radius"), 0, "obstacles[1].radius", "> 0"),
    (("obstacles", 1, "radius"), -2, "obstacles[1].radius", "> 0"),
    (("random_obstacles", "radius"), 0, "random_obstacles.radius", "> 0"),
    (("random_obstacles", "speed"), [-1, 2], "random_obstacles.speed[0]", ">= 0"),
    (("perception", "rate"), 0, "perception.rate", "> 0"),
    (("perception", "position_noise"), -1, "perception.position_noise", ">= 0"),
    # absurd magnitudes
    (("route", 1, 0), 1e6, "route[1]", "absurd"),
    (("route", 1, 0), 10**400, "route[1][0]", "large"),
    (("obstacles", 0, "position", 2), -2e5, "obstacles[0].position", "absurd"),
    (("vehicle", "max_speed"), 1000, "vehicle.max_speed", "absurd"),
    (("vehicle", "max_accel"), 1e4, "vehicle.max_accel", "absurd"),
    (("vehicle", "sensing_range"), 1e9, "vehicle.sensing_range", "absurd"),
    (("obstacles", 0, "velocity"), [80, 80, 0], "obstacles[0].velocity", "absurd"),
    (("obstacles", 0, "velocity"), [500, 0, 0], "obstacles[0].velocity", "absurd"),
    (("random_obstacles", "count"), 100000, "random_obstacles.count", "[0, 1000]"),
    (("random_obstacles", "speed"), [1, 500], "random_obstacles.speed[1]", "absurd"),
    (("obstacles",), [{"id": f"o{i}", "position": [1000 + i, 0, 0], "radius": 1} for i in range(1001)],
     "obstacles", "too many"),
    # route of one point, coincident waypoints
    (("route",), [[0, 0, 10]], "route", "at least 2"),
    (("route",), [], "route", "at least 2"),
    (("route", 1), [0, 0, 10], "route[1]", "coincides"),
    # duplicate / reserved ids
    (("obstacles", 1, "id"), "a", "obstacles[1].id", "duplicate"),
    (("obstacles", 1, "id"), "rnd-0", "obstacles[1].id", "reserved"),
    (("obstacles", 1, "id"), "a,b", "obstacles[1].id", "letters"),
    # frame
    (("frame",), "local_ned", "frame", "local_enu"),
    (("frame",), "LOCAL_ENU", "frame", "local_enu"),
    # start inside an (inflated) obstacle; waypoints inside static obstacles
    (("obstacles", 0, "position"), [0, 0, 10], "obstacles[0].position", "start"),
    (("obstacles", 0, "position"), [2.4, 0, 10], "obstacles[0].position", "inside"),  # 2+0.3+0.2
    (("obstacles", 1, "position"), [100, 1, 10], "route[2]", "static"),
    (("obstacles", 1, "position"), [50, 0, 12], "route[1]", "static"),
    # random generator: bounds, speed range, fit, room
    (("random_obstacles", "bounds", "min"), [0, 10, 0], "random_obstacles.bounds", "min must be < max"),
    (("random_obstacles", "bounds", "max"), [100, 10, -1], "random_obstacles.bounds", "axis z"),
    (("random_obstacles", "speed"), [2.0, 0.5], "random_obstacles.speed", "reversed"),
    (("random_obstacles", "speed"), [1, 2, 3], "random_obstacles.speed", "[min, max]"),
    (("random_obstacles", "radius"), 10.0, "random_obstacles.radius", "do not fit"),
    (("random_obstacles", "bounds"), {"min": [-2, -2, 8], "max": [2, 2, 12]},
     "random_obstacles.bounds", "too little room"),
    (("random_obstacles", "seed"), -1, "random_obstacles.seed", "integer"),
    # planner parameters out of range
    (("planner", "risk"), 0, "planner.risk", "> 0"),
    (("planner", "risk"), 0.6, "planner.risk", "<= 0.5"),
    (("planner", "expansion"), 1.0, "planner.expansion", "> 1"),
    (("planner", "expansion"), 0.5, "planner.expansion", "> 1"),
    (("planner", "spacing"), 0, "planner.spacing", "> 0"),
    (("planner", "margin"), -0.1, "planner.margin", ">= 0"),
    (("planner", "horizon"), -1, "planner.horizon", "> 0"),
    (("planner", "goal_tolerance"), 0, "planner.goal_tolerance", "> 0"),
    (("planner", "cruise_speed"), 6.0, "planner.cruise_speed", "max_speed"),
    (("planner", "cruise_speed"), 0, "planner.cruise_speed", "> 0"),
    (("planner",), [0.05], "planner", "mapping"),
    # geofence and yaw
    (("geofence", "max"), [110, 20, 5], "route[0]", "geofence"),
    (("geofence", "max"), [110, -30, 30], "geofence", "min must be < max"),
    (("yaw",), "north", "yaw", "travel"),
    (("yaw",), 720, "yaw", "<= 360"),
    (("yaw",), math.nan, "yaw", "finite"),
]


def test_base_mission_is_valid() -> None:
    m = mission_from_dict(copy.deepcopy(BASE), "base.yaml")
    assert m.name == "base" and m.route.shape == (3, 3)
    assert [o.id for o in m.obstacles] == ["a", "b"]
    assert m.obstacles[1].static and not m.obstacles[0].static
    assert m.planner.cruise_speed == 4.0 and m.yaw == 90.0
    assert m.obstacle_count == 7


@pytest.mark.parametrize(("path", "value", "field", "word"), BAD,
                         ids=[f"{'.'.join(map(str, b[0]))}={str(b[1])[:20]}" for b in BAD])
def test_bad_value_names_the_field(path: tuple[Any, ...], value: Any, field: str, word: str) -> None:
    doc = _apply(BASE, path, value)
    text = yaml.safe_dump(doc, sort_keys=False)
    with pytest.raises(MissionError) as info:
        parse_mission(text, "bad.yaml")
    err = info.value
    msg = str(err)
    assert err.field == field, msg
    assert msg.startswith(f"bad.yaml: {field}: "), msg
    assert word in msg, msg
    assert "\n" not in msg and len(msg) < 300, msg


BAD_TEXT: list[tuple[str, str | bytes, str, str]] = [
    ("empty", "", "<document>", "empty"),
    ("comments only", "# nothing\n", "<document>", "empty"),
    ("top list", "- a\n- b\n", "<document>", "mapping"),
    ("top scalar", "hello\n", "<document>", "mapping"),
    ("syntax", "name: [unclosed\nframe: local_enu\n", "line", "YAML error"),
    ("tab indent", "name: x\n\tframe: y\n", "line", "YAML error"),
    ("alias", "a: &x [1, 2]\nb: *x\n", "line 1", "anchors"),
    ("bomb", "a: &a [1,1,1,1]\nb: &b [*a,*a,*a,*a]\nc: [*b,*b,*b,*b]\n", "line 1", "not allowed"),
    ("merge key", "v: {a: 1}\nw:\n  <<: {b: 2}\n", "line 3", "merge"),
    ("duplicate key", "name: a\nname: b\n", "line 2", "duplicate key"),
    ("deep", "a: " + "[" * 100 + "]" * 100 + "\n", "line 1", "nesting"),
    ("python tag", "name: !!python/object/apply:os.system ['true']\n", "line 1", "YAML error"),
    ("bool key", "on: 1\n", "<document>", "keys must be strings"),
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "<file>", "binary"),
    ("latin-1", b"name: caf\xe9\n", "<file>", "UTF-8"),
    ("control char", "name: a\x07b\n", "<yaml>", "unacceptable character"),
    ("huge", "a: 1\n" * (MAX_FILE_BYTES // 5 + 10), "<file>", "too large"),
    ("many nodes", "a: [" + "0," * 250_000 + "]\n", "line 1", "too many YAML nodes"),
    ("two documents", "a: 1\n---\nb: 2\n", "line", "single document"),
]


@pytest.mark.parametrize("libyaml", [True, False], ids=["libyaml", "pure-python"])
@pytest.mark.parametrize(("label", "text", "field", "word"), BAD_TEXT, ids=[b[0] for b in BAD_TEXT])
def test_bad_text(label: str, text: str | bytes, field: str, word: str, libyaml: bool,
                  monkeypatch: pytest.MonkeyPatch) -> None:
    if not libyaml:  # the slow fallback: same refusals (node cap scaled down to keep it quick)
        monkeypatch.setattr("vosc_mission.mission_yaml._CSafeLoader", None)
        monkeypatch.setattr("vosc_mission.mission_yaml.MAX_EVENTS", 20_000)
    elif mission_module._CSafeLoader is None:
        pytest.fail("PyYAML was built without libyaml (pip install pyyaml from a wheel)")
    with pytest.raises(MissionError) as info:
        parse_mission(text, "t.yaml")
    msg = str(info.value)
    assert info.value.field.startswith(field), msg
    assert word in msg, msg
    assert "\n" not in msg, msg


def test_file_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cases: dict[str, Path] = {"no such file": tmp_path / "missing.yaml",
                              "directory": tmp_path}
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    cases["too large"] = big
    for word, path in cases.items():
        with pytest.raises(MissionError) as info:
            load_mission(path)
        assert str(info.value) == f"{path}: <file>: {info.value.message}"
        assert word in info.value.message and str(path) not in info.value.message
        assert info.value.field == "<file>"
    # permission denied (the suite may run as root, so fake the OS refusal)
    locked = tmp_path / "locked.yaml"
    locked.write_text("name: x\n")

    def refuse(*_a: Any, **_k: Any) -> Any:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("builtins.open", refuse)
    with pytest.raises(MissionError, match="permission denied"):
        load_mission(locked)


def test_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.yaml"
    import os

    os.mkfifo(fifo)
    with pytest.raises(MissionError, match="not a regular file"):
        load_mission(fifo)
    with pytest.raises(MissionError) as info:
        load_mission("/dev/zero")
    assert str(info.value) == "/dev/zero: <file>: not a regular file"


def _assert_frozen(m: Mission) -> None:
    arrays = [m.route] + [a for o in m.obstacles for a in (o.position, o.velocity)]
    if m.random_obstacles is not None:
        arrays += [m.random_obstacles.lower, m.random_obstacles.upper]
    if m.geofence is not None:
        arrays += list(m.geofence)
    for arr in arrays:
        assert isinstance(arr, np.ndarray) and not arr.flags.writeable
        assert np.isfinite(arr).all()
        with pytest.raises(ValueError):
            arr[0] = 1.0


def test_frozen_and_read_only() -> None:
    m = mission_from_dict(copy.deepcopy(BASE))
    _assert_frozen(m)
    with pytest.raises(AttributeError):
        m.name = "x"  # type: ignore[misc]


def test_round_trip_dump_load(tmp_path: Path) -> None:
    m = mission_from_dict(copy.deepcopy(BASE), "base.yaml")
    path = tmp_path / "mission.yaml"
    path.write_text(dump_mission(m))
    back = load_mission(path)
    assert back == m
    assert back.source == str(path)
    # the world regenerates identically from the dumped generator + seed
    w1, w2 = m.world(), back.world()
    assert w1.ids == w2.ids and np.array_equal(w1.position, w2.position)
    assert np.array_equal(w1.velocity, w2.velocity)
    # a changed mission is not equal, and the dump of a re-seeded mission carries the seed
    assert mission_from_dict(_apply(BASE, ("obstacles", 0, "radius"), 2.5)) != m
    reseeded = parse_mission(dump_mission(m.with_seed(42)))
    assert reseeded.random_obstacles is not None and reseeded.random_obstacles.seed == 42
    assert reseeded != m


def test_round_trip_minimal_defaults() -> None:
    doc = {k: BASE[k] for k in ("name", "frame", "vehicle", "route")}
    m = mission_from_dict(copy.deepcopy(doc))
    assert m.obstacles == () and m.random_obstacles is None and m.geofence is None
    assert m.yaw == "travel" and m.planner.cruise_speed is None
    assert parse_mission(dump_mission(m)) == m


def test_world_listed_obstacles_move_freely() -> None:
    m = mission_from_dict(_apply(BASE, ("random_obstacles",), DELETE))
    w = m.world()
    assert w.ids == ("a", "b")
    state = w.at(100.0)
    np.testing.assert_allclose(state.position[0], [30, 5 - 100, 10])  # no bounds: free flight
    np.testing.assert_allclose(state.position[1], [70, -5, 10])  # omitted velocity = static
    np.testing.assert_allclose(state.radius, [2.0, 3.0])


def test_world_random_is_deterministic_per_seed() -> None:
    m = mission_from_dict(copy.deepcopy(BASE))
    a, b = m.world(), m.world()
    assert a.ids[2:] == tuple(f"rnd-{i}" for i in range(5))
    assert np.array_equal(a.position, b.position) and np.array_equal(a.velocity, b.velocity)
    c = m.world(seed=4)
    assert not np.array_equal(a.position[2:], c.position[2:])
    assert np.array_equal(c.position, m.with_seed(4).world().position)
    assert np.array_equal(m.world(seed=3).position, a.position)  # seed 3 is the file's seed


def test_world_random_respects_bounds_speeds_and_keep_out() -> None:
    doc = _apply(BASE, ("random_obstacles", "count"), 300)
    m = mission_from_dict(doc)
    r = m.random_obstacles
    assert r is not None
    for seed in range(5):
        w = m.world(seed)
        rnd = slice(2, None)
        speed = np.linalg.norm(w.velocity[rnd], axis=1)
        assert ((speed >= r.speed_min - 1e-12) & (speed <= r.speed_max + 1e-12)).all()
        keep_out = r.radius + m.vehicle.body_radius + 0.5
        for point in (m.start, m.goal):
            assert (np.linalg.norm(w.position[rnd] - point, axis=1) > keep_out).all()
        lo, hi = r.lower + r.radius, r.upper - r.radius
        for t in np.linspace(0.0, 500.0, 101):
            p = w.at(float(t)).position[rnd]
            assert (p >= lo - 1e-9).all() and (p <= hi + 1e-9).all(), t
        # the bouncing obstacles really move across the box (not stuck on a wall)
        assert np.ptp(np.stack([w.at(float(t)).position[rnd] for t in (0, 50, 100)]), axis=0).max() > 1


def test_world_random_directions_cover_the_sphere() -> None:
    doc = _apply(BASE, ("random_obstacles", "count"), 1000)
    w = mission_from_dict(doc).world(0)
    d = w.velocity[2:] / np.linalg.norm(w.velocity[2:], axis=1, keepdims=True)
    assert np.abs(d.mean(axis=0)).max() < 0.1  # isotropic: mean direction ~ 0
    assert (d[:, 2] > 0.5).any() and (d[:, 2] < -0.5).any()  # 3D, not planar


def test_world_bad_seed_is_refused() -> None:
    m = mission_from_dict(copy.deepcopy(BASE))
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ValueError):
            m.world(bad)  # type: ignore[arg-type]


runner = CliRunner()


def test_cli_validate_ok(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(dump_mission(mission_from_dict(copy.deepcopy(BASE))))
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == f"ok: {path}: base, 3 waypoints, 7 obstacles (2 listed, 5 random, seed 3)"


@pytest.mark.parametrize("content", ["vehicle: {max_speed: .nan}\n", "", "\x00\x01", None, "dir"])
def test_cli_validate_bad_exits_2_with_one_line(tmp_path: Path, content: str | None) -> None:
    path = tmp_path / "bad.yaml"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_text(content)
    result = runner.invoke(app, ["validate", str(path)])
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{path}: "), result.output


def test_cli_validate_subprocess_no_traceback(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_apply(BASE, ("obstacles", 1, "radius"), -1)))
    proc = subprocess.run(
        [sys.executable, "-m", "vosc_mission.cli", "validate", str(path)],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip() == f"{path}: obstacles[1].radius: must be > 0 m, got -1"
    assert "Traceback" not in proc.stderr


def test_long_and_control_character_keys_stay_one_short_line() -> None:
    for key in ("k" * 10000, "a\nb", "\x1b[31mred", "ключ"):
        doc = _apply(BASE, ("vehicle", key), 1)
        with pytest.raises(MissionError) as info:
            mission_from_dict(doc, "k.yaml")
        msg = str(info.value)
        assert msg.startswith("k.yaml: vehicle.") and "unknown key" in msg
        assert "\n" not in msg and "\x1b" not in msg and len(msg) < 300, msg
