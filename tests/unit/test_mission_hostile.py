"""Hostile input (docs/robustness.md): generated and mutated missions either load as a valid, finite
Mission or raise one one-line MissionError; never another exception, hang or NaN."""

from __future__ import annotations

import copy
import math
import os
from typing import Any

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.unit.test_mission import BASE
from vosc_mission.core.tuning import get_path, leaves
from vosc_mission.core.types import PlannerParams
from vosc_mission.mission import (
    Mission,
    MissionError,
    dump_mission,
    mission_from_dict,
    parse_mission,
)

# Default: 150 fixed (derandomized) examples per test, a few seconds. For a long random
# hunt: VOSC_MISSION_FUZZ=5000 pytest tests/unit/test_mission_hostile.py
_FUZZ = os.environ.get("VOSC_MISSION_FUZZ")
SETTINGS = settings(max_examples=int(_FUZZ) if _FUZZ else 150, deadline=None,
                    derandomize=not _FUZZ, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])

SPECIAL = [math.nan, math.inf, -math.inf, -1, 0, -0.0, 1e-300, 1e6, 1e300, 10**400, -(10**30),
           True, False, None, "", "5", "nan", ".inf", [], {}, [1, 2], [1, 2, 3, 4],
           [math.nan, 0, 0], "rnd-0", "local_ned", "travel"]

leaf = st.one_of(
    st.sampled_from(SPECIAL),
    st.none(), st.booleans(),
    st.integers(min_value=-(10**40), max_value=10**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
junk = st.recursive(
    leaf,
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=10), kids, max_size=4),
    max_leaves=12,
)


def check_outcome(build: Any) -> Mission | None:
    """Run `build()`; it must give a sound Mission or a one-line MissionError."""
    try:
        m = build()
    except MissionError as err:
        msg = str(err)
        assert msg and "\n" not in msg and "\r" not in msg, repr(msg)
        assert len(msg) < 400 and msg.isprintable(), repr(msg)
        assert msg.startswith(f"{err.source}: {err.field}: ")
        return None
    assert isinstance(m, Mission)
    arrays = [m.route] + [a for o in m.obstacles for a in (o.position, o.velocity)]
    if m.random_obstacles is not None:
        arrays += [m.random_obstacles.lower, m.random_obstacles.upper]
    if m.geofence is not None:
        arrays += list(m.geofence)
    for arr in arrays:
        assert np.isfinite(arr).all() and not arr.flags.writeable
    box = ("max_climb", "max_descent", "max_horizontal")  # PX4's, set at connect: inf here
    assert all(getattr(m.vehicle, k) == math.inf for k in box)
    scalars = [*[x for k, x in vars(m.vehicle).items() if k not in box],
               *[o.radius for o in m.obstacles],
               *[get_path(m.planner, k) for k, _, _ in leaves(PlannerParams)
                 if get_path(m.planner, k) is not None], *vars(m.perception).values()]
    assert all(math.isfinite(x) for x in scalars)
    assert m.vehicle.max_speed > 0 and m.vehicle.max_accel > 0 and m.vehicle.sensing_range > 0
    assert m.route.shape[0] >= 2 and m.route.shape[1] == 3
    w = m.world()
    assert np.isfinite(w.position).all() and np.isfinite(w.velocity).all()
    assert np.isfinite(w.at(123.4).position).all()
    assert parse_mission(dump_mission(m)) == m
    return m


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for key in path:
        doc = doc[key]
    return doc


def _typo(data: st.DataObject, key: str) -> str:
    if not key:
        return "x"
    i = data.draw(st.integers(0, len(key) - 1))
    op = data.draw(st.sampled_from(["drop", "double", "swap", "upper", "space"]))
    if op == "drop":
        return key[:i] + key[i + 1:] or "x"
    if op == "double":
        return key[:i] + key[i] + key[i:]
    if op == "swap" and i + 1 < len(key):
        return key[:i] + key[i + 1] + key[i] + key[i + 2:]
    if op == "upper":
        return key.upper()
    return key + " "


def mutate(data: st.DataObject, doc: dict[str, Any]) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = _paths(doc)
        path = data.draw(st.sampled_from(paths[1:] if len(paths) > 1 else paths))
        parent = _get(doc, path[:-1]) if path else None
        key = path[-1] if path else None
        op = data.draw(st.sampled_from(["delete", "replace", "insert", "typo", "resize"]))
        if parent is None:
            return doc
        if op == "delete":
            del parent[key]
        elif op == "replace":
            parent[key] = data.draw(junk)
        elif op == "insert" and isinstance(parent, dict):
            new_key = data.draw(st.text(min_size=1, max_size=12) | st.sampled_from(list(parent)))
            parent[new_key] = data.draw(junk)
        elif op == "typo" and isinstance(parent, dict) and isinstance(key, str):
            parent[_typo(data, key)] = parent.pop(key)
        elif op == "resize" and isinstance(parent[key], list):
            lst = parent[key]
            if lst and data.draw(st.booleans()):
                lst.pop()
            else:
                lst.append(data.draw(junk))
        if not doc:
            return doc
    return doc


@SETTINGS
@given(st.data())
def test_mutated_base_mission(data: st.DataObject) -> None:
    doc = mutate(data, BASE)
    check_outcome(lambda: mission_from_dict(doc, "mutant.yaml"))
    try:
        text = yaml.safe_dump(doc)
    except (yaml.YAMLError, ValueError, OverflowError):
        return
    check_outcome(lambda: parse_mission(text, "mutant.yaml"))


@SETTINGS
@given(st.data())
def test_mutated_shipped_text(data: st.DataObject) -> None:
    """Character-level damage to a real mission file's text."""
    from tests.unit.test_mission_files import FILES

    path = data.draw(st.sampled_from(FILES))
    text = path.read_text()
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text)))
        j = min(len(text), i + data.draw(st.integers(0, 8)))
        text = text[:i] + data.draw(st.text(max_size=6) | st.sampled_from(
            ["\n", ":", "-", "[", "]", "{", "}", "&a ", "*a", ".nan", "!!python/none", "\t", " "])) + text[j:]
    check_outcome(lambda: parse_mission(text, str(path)))


@SETTINGS
@given(st.binary(max_size=300) | st.text(max_size=300).map(str))
def test_random_bytes_or_text(raw: bytes | str) -> None:
    check_outcome(lambda: parse_mission(raw, "noise.yaml"))


@SETTINGS
@given(junk)
def test_junk_documents(doc: Any) -> None:
    check_outcome(lambda: mission_from_dict(doc, "junk.yaml"))


finite = st.floats(-1000, 1000, allow_nan=False)
point = st.tuples(finite, finite, finite).map(list)


@st.composite
def plausible_missions(draw: st.DrawFn) -> dict[str, Any]:
    """Missions built to be valid: they must load."""
    route = draw(st.lists(point, min_size=2, max_size=6, unique_by=lambda p: tuple(round(c) for c in p)))
    body = draw(st.floats(0, 2))
    margin = draw(st.floats(0, 2))
    speed = draw(st.floats(0.1, 100))
    start = np.array(route[0])
    obstacles = []
    for i in range(draw(st.integers(0, 5))):
        radius = draw(st.floats(0.01, 20))
        u = np.array(draw(st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 1)))
        pos = start + u / np.linalg.norm(u) * (radius + body + margin + draw(st.floats(0.1, 50)))
        vel = draw(st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50)).filter(
            lambda v: 0 < np.linalg.norm(v) <= 100))
        obstacles.append({"id": f"o{i}", "position": pos.tolist(), "velocity": list(vel),
                          "radius": radius})
    doc: dict[str, Any] = {
        "name": draw(st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,20}", fullmatch=True)),
        "frame": "local_enu",
        "vehicle": {"max_speed": speed, "max_accel": draw(st.floats(0.1, 100)),
                    "body_radius": body, "sensing_range": draw(st.floats(0.1, 1000))},
        "route": route,
        "obstacles": obstacles,
        "planner": {"margin": margin, "risk": draw(st.floats(1e-6, 0.5)),
                    "expansion": draw(st.floats(1.01, 10)),
                    "cruise_speed": draw(st.floats(0.05, 1.0)) * speed},
        "yaw": draw(st.sampled_from(["travel", 0, 45.5, -180])),
    }
    if draw(st.booleans()):
        lo = np.min(route, axis=0) - 60
        hi = np.max(route, axis=0) + 60
        doc["random_obstacles"] = {
            "count": draw(st.integers(0, 50)), "seed": draw(st.integers(0, 2**63 - 1)),
            "bounds": {"min": lo.tolist(), "max": hi.tolist()}, "radius": draw(st.floats(0.01, 5)),
            "speed": sorted([draw(st.floats(0, 10)), draw(st.floats(0, 10))]),
        }
    return doc


@SETTINGS
@given(plausible_missions())
def test_plausible_missions_load_and_round_trip(doc: dict[str, Any]) -> None:
    m = check_outcome(lambda: parse_mission(yaml.safe_dump(doc), "gen.yaml"))
    assert m is not None, "a mission built to be valid was refused"


@SETTINGS
@given(plausible_missions(), st.data())
def test_mutated_plausible_missions(doc: dict[str, Any], data: st.DataObject) -> None:
    check_outcome(lambda: mission_from_dict(mutate(data, doc), "gen.yaml"))
