"""The planner's tuning as one tree of frozen records (the nested fields of PlannerParams).

Each leaf field carries its unit, its valid range and one line on what it does in the
field's metadata: the mission parser builds the `planner:` section from these fields (a
new field is accepted and range-checked without touching the parser), and docs/tuning.md
lists them. Defaults are the values the planner was tuned with (docs/planner.md).

Pure data, no I/O. Units: m, s, m/s, 1/s.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any


def knob(default: Any, unit: str, doc: str, *, gt: float | None = None,
         ge: float | None = None, le: float | None = None, lt: float | None = None) -> Any:
    """A tuning field: default, unit ("" for none), one-line doc, the valid range."""
    bounds = {k: x for k, x in (("gt", gt), ("ge", ge), ("le", le), ("lt", lt))
              if x is not None}
    return dataclasses.field(default=default,
                             metadata={"unit": unit, "doc": doc, "bounds": bounds})


@dataclass(frozen=True)
class ReplanTuning:
    """Algorithm 1's local replanning: how often, where, and when a local spline is left."""

    period: float = knob(0.5, "s", "replan at most this often while threats remain",
                         gt=0, le=60)
    backoff: float = knob(1.0, "s", "wait after an attempt whose local trajectory was refused",
                          gt=0, le=60)
    min_insertion_time: float = knob(
        0.3, "s", "closer insertion points are left to the velocity filter", ge=0, le=60)
    drift_limit: float = knob(5.0, "m", "a local trajectory farther than this from the "
                              "vehicle is dropped", gt=0, le=1000)
    sample_dt: float = knob(0.05, "s", "sampling step of a local trajectory's tracker",
                            gt=0, le=1)
    pass_rounds: int = knob(3, "", "rounds fitting the obstacle's predicted passing time "
                            "(Eq. 28) to the local spline's own (1: the closest approach "
                            "under v* only)", ge=1, le=20)
    pass_tolerance: float = knob(0.1, "s", "passing-time agreement that ends those rounds",
                                 gt=0, le=10)


@dataclass(frozen=True)
class SearchTuning:
    """How much the VOSC search may try per decision (core.vosc.SearchBudget's fields;
    the defaults are the flown ones, a test keeps the two equal)."""

    samples: int = knob(12, "", "generatrices sampled per cone boundary", ge=6, le=64)
    max_generators: int = knob(8, "", "most urgent threats whose boundaries generate "
                               "candidates", ge=2, le=64)
    batch_budget: int = knob(12_000, "", "candidates x cones per batch (hundreds of cones "
                             "get fewer samples and generators)", ge=1_000, le=1_000_000)
    cascade: int = knob(8, "", "cones tested first against every candidate", ge=1, le=64)


@dataclass(frozen=True)
class AvoidTuning:
    """The VOSC velocity filter: the room it keeps, the delay it assumes, its cost."""

    latency: float = knob(0.1, "s", "assumed delay before a new velocity command takes "
                          "effect", ge=0, le=5)
    buffer: float = knob(0.3, "m", "kept between the vehicle and every inflated radius R~",
                         ge=0, le=100)
    surprise: float = knob(0.25, "s", "moving obstacles are inflated by this times their "
                           "speed", ge=0, le=10)
    commit: float = knob(0.3, "", "share of the turn away from the current velocity added "
                         "to the VOSC cost", ge=0, le=10)
    spare: float = knob(0.2, "m", "extra room the VOSC candidates keep when they can",
                        ge=0, le=100)
    sensing_limit: bool = knob(True, "", "cap the desired speed to what the sensing range "
                               "can still stop")
    min_safe_speed: float = knob(0.5, "m/s", "floor of the sensing-limited speed", ge=0,
                                 le=100)
    own_uncertainty: bool = knob(True, "", "add the autopilot's own position covariance "
                                 "(PX4's ODOMETRY) to every track's before the Eq. 7 "
                                 "inflation: tracks and virtual obstacles given in the local "
                                 "frame carry the estimator's error too; false for tracks "
                                 "measured relative to the vehicle")
    search: SearchTuning = dataclasses.field(default_factory=lambda: SearchTuning())


@dataclass(frozen=True)
class ApproachTuning:
    """The end of the route and hold waypoints: the direct approach and when it starts."""

    final_time: float = knob(0.6, "s", "global trajectory left from which the approach to "
                             "the goal is direct", ge=0, le=60)
    gain: float = knob(1.5, "1/s", "direct approach: speed = gain x distance near the "
                       "target", gt=0, le=100)
    hold_approach: float = knob(0.5, "m", "path length before a hold waypoint from which "
                                "it is flown at straight", ge=0, le=1000)
    hold_speed: float = knob(0.3, "m/s", "a hold's time runs once the vehicle is this slow "
                             "within its radius", gt=0, le=100)


@dataclass(frozen=True)
class TrackingTuning:
    """Progress-based tracking of the global and local trajectories (core.guidance)."""

    gain: float = knob(1.2, "1/s", "position correction toward the nearest trajectory "
                       "point", ge=0, le=100)
    lead: float = knob(0.3, "s", "feed-forward read this far ahead of the nearest point",
                       ge=0, le=10)
    window: float = knob(2.0, "s", "how far ahead the nearest point of a local trajectory "
                         "is searched per step", gt=0, le=60)


@dataclass(frozen=True)
class EscapeTuning:
    """Static pockets (core.escape): when the vehicle counts as trapped, how it backs out
    and how long the virtual sphere around the cluster lives."""

    enabled: bool = knob(True, "", "back off and go around a static cluster that traps "
                         "the vehicle")
    backoff_speed: float = knob(0.6, "", "share of the cruise speed flown while backing "
                                "out of a pocket", gt=0, le=1)
    stuck_time: float = knob(6.0, "s", "without progress or displacement: trapped", gt=0,
                             le=3600)
    stuck_progress: float = knob(0.5, "s", "of global trajectory that count as progress",
                                 ge=0, le=3600)
    static_speed: float = knob(0.2, "m/s", "obstacles slower than this may form a pocket",
                               ge=0, le=100)
    seed_gap: float = knob(3.0, "m", "static obstacles whose inflated surface is this close "
                           "seed the cluster", ge=0, le=1000)
    touch_gap: float = knob(0.6, "m", "inflated spheres closer than this (surface gap) "
                            "close the pocket", ge=0, le=1000)
    backoff_clear: float = knob(1.0, "m", "the back-off ends this far outside the virtual "
                                "sphere", ge=0, le=1000)
    crumb_dt: float = knob(0.25, "s", "between breadcrumbs of the vehicle's own path",
                           gt=0, le=60)
    crumbs: int = knob(480, "", "breadcrumbs kept", ge=1, le=1_000_000)
    virtual_ttl: float = knob(60.0, "s", "a virtual sphere is forgotten after this", gt=0,
                              le=86400)
    backoff_stall: float = knob(3.0, "s", "without reaching a breadcrumb: the back-off and "
                                "its sphere are given up", gt=0, le=3600)
    max_virtual: int = knob(4, "", "virtual spheres kept at once (oldest dropped)", ge=1,
                            le=1000)


def nested_records(cls: type) -> dict[str, type]:
    """The fields of dataclass `cls` that are themselves dataclasses: name -> type."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)
            if dataclasses.is_dataclass(hints[f.name])}


def leaves(cls: type, prefix: str = "") -> list[tuple[str, dataclasses.Field, type]]:
    """Every leaf field of the tree under `cls` as (dotted path, field, type), in order."""
    hints = typing.get_type_hints(cls)
    out: list[tuple[str, dataclasses.Field, type]] = []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            out.extend(leaves(t, f"{prefix}{f.name}."))
        else:
            out.append((prefix + f.name, f, t))
    return out


def replace_path(obj: Any, path: str, value: Any) -> Any:
    """`obj` (a frozen record) with the leaf at dotted `path` set to `value`."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})


def get_path(obj: Any, path: str) -> Any:
    """The leaf at dotted `path` of `obj`."""
    for name in path.split("."):
        obj = getattr(obj, name)
    return obj
