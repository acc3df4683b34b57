"""The YAML spec of `vosc bench sweep`: planners x scenario families x seeds x parameter points.

Validated like a mission file: every problem raises MissionError, whose str() is one line
naming the spec file, the field (dotted path such as `grid.risk[2]`) and the value.

    planners: [vosc, dwa]
    families:
      - {family: exp3-random, counts: [4, 8]}   # a family `vosc bench paper` knows
      - {family: exp1-single-dynamic}           # scripted: one run per planner and point
      - {mission: ../missions/my_room.yaml, counts: [6]}  # a mission file (path relative
                                                          # to the spec file)
    seeds: 100                # 0..99; or {start: 500, count: 100}; or a list [1, 5, 9]
    grid:                     # every combination (or `random:` below, not both)
      risk: [0.01, 0.05, 0.2]
      margin: [0.0, 0.1, 0.3]  # m
    random: {samples: 20, seed: 0, risk: [0.01, 0.2], margin: [0.0, 0.5]}  # uniform

Any number of the planner's tuning may be swept (risk, margin m, expansion, spacing m,
cruise_speed m/s, horizon s, goal_tolerance m, and the nested records by dotted path:
avoid.buffer m, replan.period s, ...: docs/tuning.md); each value is checked with the mission parser's own
bounds against every family's vehicle.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from vosc_mission.core.tuning import leaves, replace_path
from vosc_mission.core.types import PlannerParams
from vosc_mission.mission import Mission, MissionError, load_mission
from vosc_mission.mission_check import _V, _planner, _show
from vosc_mission.sim.bench import (
    DENSE,
    EXP1,
    EXP2,
    EXP3,
    FAST,
    FAST_FACTOR,
    MISSION_FILES,
    NOISE_M,
    NOISY,
    _random_variant,
    default_missions_dir,
)

# every number of the planner's tuning tree, nested ones by dotted path (avoid.buffer)
PARAM_NAMES: tuple[str, ...] = tuple(k for k, _, t in leaves(PlannerParams)
                                     if t not in (bool, int))
KNOWN_FAMILIES: tuple[str, ...] = (EXP1, EXP2, EXP3, DENSE, NOISY, FAST)
DEFAULT_COUNTS = {EXP3: (2, 3, 4, 5, 6, 7, 8), DENSE: (16, 32), NOISY: (4, 8), FAST: (2, 4)}
MAX_RUNS = 10_000_000  # runs in one spec (absurd beyond)
MAX_SEEDS = 1_000_000
MAX_POINTS = 100_000
MAX_SPEC_BYTES = 1 << 20
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_TOP = ("planners", "families", "seeds", "grid", "random", "name")


@dataclass(frozen=True)
class Scenario:
    """One family at one obstacle count: the base mission every seed and point varies."""

    experiment: str  # family name (results.csv `experiment` column)
    obstacles: int  # obstacle count (random ones replaced per seed)
    mission: Mission  # random_obstacles.count already set; seed set per run
    seeded: bool  # False: deterministic, flown with seed 0 only


@dataclass(frozen=True)
class SweepSpec:
    """A validated spec: what to run; `points` are dicts PlannerParams field -> value."""

    source: str
    name: str
    planners: tuple[str, ...]
    scenarios: tuple[Scenario, ...]
    seeds: tuple[int, ...]
    params: tuple[str, ...]  # swept parameter names, in spec order
    points: tuple[tuple[float, ...], ...]  # one value per name in `params`
    mode: str  # "grid", "random" or "none"

    def point_dict(self, point: tuple[float, ...]) -> dict[str, float]:
        return dict(zip(self.params, point, strict=True))

    @property
    def total_runs(self) -> int:
        n = sum(len(self.seeds) if s.seeded else 1 for s in self.scenarios)
        return n * len(self.planners) * len(self.points)


def load_spec(path: str | Path, missions_dir: Path | None = None) -> SweepSpec:
    """Read and validate a sweep spec. Raises MissionError (never another error)."""
    p = Path(path)
    source = str(p)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise MissionError(source, "<file>", "no such file") from None
    except IsADirectoryError:
        raise MissionError(source, "<file>", "is a directory, not a sweep spec") from None
    except OSError as exc:
        raise MissionError(source, "<file>", f"cannot read ({exc.strerror})") from None
    if len(raw) > MAX_SPEC_BYTES:
        raise MissionError(source, "<file>", f"file too large (> {MAX_SPEC_BYTES} bytes)")
    try:
        doc = yaml.safe_load(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise MissionError(source, "<file>", "not UTF-8 text") from None
    except yaml.YAMLError as exc:
        raise MissionError(source, "<yaml>", f"YAML error: {' '.join(str(exc).split())}") from None
    return parse_spec(doc, source, p.resolve().parent, missions_dir or default_missions_dir())


def parse_spec(doc: Any, source: str, base_dir: Path, missions_dir: Path) -> SweepSpec:
    """Validate an already-parsed spec document (paths relative to base_dir)."""
    from vosc_mission.planners import PLANNER_NAMES

    v = _V(source)
    if doc is None:
        raise v.fail("<document>", "empty file: no sweep in it")
    d = v.mapping(doc, "", ("planners", "families"), _TOP[2:])
    if "grid" in d and "random" in d:
        raise v.fail("random", "give either grid: or random:, not both")
    name = v.string(d.get("name", "sweep"), "name", _NAME_RE,
                    "must be 1-64 letters, digits, '_', '.' or '-'")
    planners = _names(v, d["planners"], "planners", PLANNER_NAMES)
    seeds = _seeds(v, d.get("seeds", 1))
    scenarios = tuple(s for i, f in enumerate(v.listing(d["families"], "families", 100))
                      for s in _family(v, f, f"families[{i}]", base_dir, missions_dir))
    if not scenarios:
        raise v.fail("families", "must name at least one family or mission")
    seen = [(s.experiment, s.obstacles) for s in scenarios]
    if len(set(seen)) != len(seen):
        dup = next(k for k in seen if seen.count(k) > 1)
        raise v.fail("families", f"{dup[0]} with {dup[1]} obstacles given twice")
    if "grid" in d:
        mode, params, points = "grid", *_grid(v, d["grid"])
    elif "random" in d:
        mode, params, points = "random", *_random(v, d["random"])
    else:
        mode, params, points = "none", (), ((),)
    section = {"grid": "grid", "random": "random"}.get(mode, "")
    for sc in scenarios:
        _check_points(v, sc, params, points, section)
    spec = SweepSpec(source, name, planners, scenarios, seeds, params, points, mode)
    if spec.total_runs > MAX_RUNS:
        raise v.fail("<document>", f"{spec.total_runs} runs (> {MAX_RUNS}, absurd)")
    return spec


def _names(v: _V, value: Any, path: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    items = v.listing(value, path, 100)
    if not items:
        raise v.fail(path, "must name at least one")
    for i, it in enumerate(items):
        if it not in allowed:
            raise v.fail(f"{path}[{i}]", f"unknown {path.rstrip('s')} {_show(it)}; "
                                          f"choose from {', '.join(allowed)}")
    if len(set(items)) != len(items):
        raise v.fail(path, f"names repeated: {_show(items)}")
    return tuple(items)


def _seeds(v: _V, value: Any) -> tuple[int, ...]:
    if isinstance(value, dict):
        d = v.mapping(value, "seeds", ("count",), ("start",))
        start = v.integer(d.get("start", 0), "seeds.start", 0, 2**62)
        count = v.integer(d["count"], "seeds.count", 1, MAX_SEEDS)
        return tuple(range(start, start + count))
    if isinstance(value, list):
        items = v.listing(value, "seeds", MAX_SEEDS)
        if not items:
            raise v.fail("seeds", "must list at least one seed")
        out = tuple(v.integer(s, f"seeds[{i}]", 0, 2**62) for i, s in enumerate(items))
        if len(set(out)) != len(out):
            raise v.fail("seeds", "seeds repeated")
        return out
    return tuple(range(v.integer(value, "seeds", 1, MAX_SEEDS)))


def _family(v: _V, value: Any, path: str, base_dir: Path, missions_dir: Path
            ) -> list[Scenario]:
    d = v.mapping(value, path, (), ("family", "mission", "counts", "name"))
    if ("family" in d) == ("mission" in d):
        raise v.fail(path, "give exactly one of family: (a bench family) or mission: (a file)")
    if "family" in d:
        fam = d["family"]
        if fam not in KNOWN_FAMILIES:
            raise v.fail(path + ".family", f"unknown family {_show(fam)}; choose from "
                                           f"{', '.join(KNOWN_FAMILIES)} or give mission:")
        if "name" in d:
            raise v.fail(path + ".name", "only for mission: entries")
        base = _load(v, missions_dir / MISSION_FILES.get(fam, MISSION_FILES[EXP3]),
                     path + ".family")
        if fam in (EXP1, EXP2):
            if "counts" in d:
                raise v.fail(path + ".counts", f"{fam} is scripted: its obstacles are fixed")
            return [Scenario(fam, len(base.world(0)), base, False)]
        counts = _counts(v, d.get("counts", list(DEFAULT_COUNTS[fam])), path + ".counts")
        vmax = base.vehicle.max_speed
        kw: dict[str, Any] = {}
        if fam == NOISY:
            kw = {"noise": NOISE_M}
        elif fam == FAST:
            kw = {"speed": (FAST_FACTOR[0] * vmax, FAST_FACTOR[1] * vmax)}
        return [Scenario(fam, n, _random_variant(base, n, 0, tag=fam, **kw), True)
                for n in counts]
    mpath = v.string(d["mission"], path + ".mission", re.compile(r"^.{1,4096}$"),
                     "must be a file path")
    mission = _load(v, (base_dir / mpath), path + ".mission")
    exp = v.string(d.get("name", Path(mpath).stem), path + ".name", _NAME_RE,
                   "must be 1-64 letters, digits, '_', '.' or '-'")
    if exp in KNOWN_FAMILIES:
        raise v.fail(path + ".name", f"{exp!r} is a bench family name; choose another")
    noisy = mission.perception.position_noise > 0
    if mission.random_obstacles is None:
        if "counts" in d:
            raise v.fail(path + ".counts", "the mission has no random_obstacles: to vary")
        return [Scenario(exp, len(mission.world(0)), mission, noisy)]
    counts = _counts(v, d.get("counts", [mission.random_obstacles.count]), path + ".counts")
    listed = len(mission.obstacles)
    return [Scenario(exp, listed + n, dataclasses.replace(
        mission, random_obstacles=dataclasses.replace(mission.random_obstacles, count=n)), True)
        for n in counts]


def _load(v: _V, file: Path, path: str) -> Mission:
    try:
        return load_mission(file)
    except MissionError as exc:
        raise v.fail(path, f"mission {exc}") from None


def _counts(v: _V, value: Any, path: str) -> tuple[int, ...]:
    items = v.listing(value, path, 100)
    if not items:
        raise v.fail(path, "must list at least one obstacle count")
    out = tuple(v.integer(c, f"{path}[{i}]", 0, 1000) for i, c in enumerate(items))
    if len(set(out)) != len(out):
        raise v.fail(path, f"counts repeated: {_show(items)}")
    return out


def _param_name(v: _V, key: str, path: str) -> None:
    if key not in PARAM_NAMES:
        raise v.fail(f"{path}.{key}", f"unknown planner parameter {_show(key)}; choose from "
                                      f"{', '.join(PARAM_NAMES)}")


def _grid(v: _V, value: Any) -> tuple[tuple[str, ...], tuple[tuple[float, ...], ...]]:
    d = v.mapping(value, "grid", (), PARAM_NAMES)
    if not d:
        raise v.fail("grid", "must sweep at least one planner parameter")
    axes = []
    for key, vals in d.items():
        _param_name(v, key, "grid")
        items = v.listing(vals, f"grid.{key}", 10_000)
        if not items:
            raise v.fail(f"grid.{key}", "must list at least one value")
        xs = tuple(v.number(x, f"grid.{key}[{i}]") for i, x in enumerate(items))
        if len(set(xs)) != len(xs):
            raise v.fail(f"grid.{key}", f"values repeated: {_show(items)}")
        axes.append(xs)
    n = math.prod(len(a) for a in axes)
    if n > MAX_POINTS:
        raise v.fail("grid", f"{n} parameter points (> {MAX_POINTS}, absurd)")
    mesh = np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T
    return tuple(d), tuple(tuple(float(x) for x in row) for row in mesh)


def _random(v: _V, value: Any) -> tuple[tuple[str, ...], tuple[tuple[float, ...], ...]]:
    d = v.mapping(value, "random", ("samples",), ("seed", *PARAM_NAMES))
    samples = v.integer(d["samples"], "random.samples", 1, MAX_POINTS)
    seed = v.integer(d.get("seed", 0), "random.seed", 0, 2**62)
    names = tuple(k for k in d if k not in ("samples", "seed"))
    if not names:
        raise v.fail("random", "must sweep at least one planner parameter (name: [low, high])")
    bounds = []
    for key in names:
        p = f"random.{key}"
        rng_ = d[key]
        if not isinstance(rng_, list) or len(rng_) != 2:
            raise v.fail(p, f"must be [low, high], got {_show(rng_)}")
        lo, hi = (v.number(x, f"{p}[{i}]") for i, x in enumerate(rng_))
        if not lo < hi:
            raise v.fail(p, f"low must be < high, got {_show(rng_)}")
        bounds.append((lo, hi))
    rng = np.random.default_rng(seed)
    lo_hi = np.array(bounds)
    pts = rng.uniform(lo_hi[:, 0], lo_hi[:, 1], size=(samples, len(names)))
    return names, tuple(tuple(float(x) for x in row) for row in pts)


def _check_points(v: _V, sc: Scenario, params: tuple[str, ...],
                  points: tuple[tuple[float, ...], ...], section: str) -> None:
    """Each value within the mission parser's bounds for this scenario's vehicle."""
    for j, name in enumerate(params):
        for x in sorted({pt[j] for pt in points}):
            changed = replace_path(sc.mission.planner, name, x)
            doc = {k: y for k, y in dataclasses.asdict(changed).items() if y is not None}
            try:
                _planner(_V(v.source), doc, sc.mission.vehicle)
            except MissionError as exc:
                raise v.fail(f"{section}.{name}", f"{exc.message} (for {sc.experiment})"
                             ) from None


def apply_point(mission: Mission, params: tuple[str, ...], point: tuple[float, ...]) -> Mission:
    """The mission with its planner section's `params` set to `point`."""
    if not params:
        return mission
    planner = mission.planner
    for name, x in zip(params, point, strict=True):
        planner = replace_path(planner, name, x)
    return dataclasses.replace(mission, planner=planner)
