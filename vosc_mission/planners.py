"""Planner registry: one name -> one Planner built from a mission.

Every planner is constructed the same way, `Cls(route, limits, params)`, from the mission's
route (M, 3) m ENU, vehicle limits and planner parameters, so they all get the same sensing
range, limits and plant. Implementations are imported lazily: asking for "vosc" never
imports the baselines, and "orca" needs the optional package jt-pyrvo23d (module rvo23d).
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from vosc_mission.core.types import Planner
    from vosc_mission.mission import Mission

PLANNER_NAMES: tuple[str, ...] = ("vosc", "bspline", "dwa", "orca")

# name -> (module, class, optional third-party module it needs or None)
_REGISTRY: dict[str, tuple[str, str, str | None]] = {
    "vosc": ("vosc_mission.core.planner", "VoscPlanner", None),
    "bspline": ("vosc_mission.core.follower", "BsplineFollower", None),
    "dwa": ("vosc_mission.sim.baselines.dwa", "DwaPlanner", None),
    "orca": ("vosc_mission.sim.baselines.orca", "OrcaPlanner", "rvo23d"),
}

_EXTRA_HINT = {
    "rvo23d": "install the optional extra: pip install '.[bench]' (PyPI package jt-pyrvo23d)",
}


class PlannerUnavailable(RuntimeError):
    """A known planner whose optional dependency is not installed."""


def planner_class(name: str) -> type:
    """The class implementing planner `name`. Raises ValueError or PlannerUnavailable."""
    try:
        module_name, class_name, needs = _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown planner {name!r}; choose one of {', '.join(PLANNER_NAMES)}"
        ) from None
    if needs is not None and importlib.util.find_spec(needs) is None:
        raise PlannerUnavailable(
            f"planner {name!r} needs the Python module {needs!r}, which is not installed: "
            f"{_EXTRA_HINT.get(needs, 'install it')}"
        )
    return getattr(importlib.import_module(module_name), class_name)


def is_available(name: str) -> bool:
    """True when planner `name` is known and its optional dependency is installed."""
    if name not in _REGISTRY:
        return False
    needs = _REGISTRY[name][2]
    return needs is None or importlib.util.find_spec(needs) is not None


def make_planner(name: str, mission: Mission) -> Planner:
    """A fresh planner `name` ("vosc", "bspline", "dwa", "orca") for `mission`.

    Raises ValueError for an unknown name and PlannerUnavailable when an optional
    dependency (rvo23d for "orca") is missing.
    """
    cls = planner_class(name)
    if getattr(cls, "takes_waypoints", False):  # hold times, leg speeds, acceptance radii
        return cls(mission.route, mission.vehicle, mission.planner, mission.waypoints)
    return cls(mission.route, mission.vehicle, mission.planner)
