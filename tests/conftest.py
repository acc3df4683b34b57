"""Shared fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from vosc_mission.kernel_cache import configure

# CI draws the same examples on every run (a red CI then means a change broke something,
# not an unlucky draw) and has no per-example deadline (two cores, flights in parallel).
# Developers keep random draws, which is how new counter-examples are found.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile(os.environ.get("VOSC_HYPOTHESIS_PROFILE", "dev"))

configure()  # before any test compiles a kernel: the per-user cache, as the CLI uses

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


@pytest.fixture(scope="session", autouse=True)
def _compiled_planner_kernel() -> None:
    """Compile (or load) the VOSC kernel once, before any test: flights started in
    subprocesses then load it from the on-disk cache instead of compiling mid-flight."""
    from vosc_mission.core.vosc import warm_up

    warm_up()


@pytest.fixture
def missions_dir() -> Path:
    return MISSIONS
