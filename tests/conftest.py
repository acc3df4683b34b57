"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

from vosc_mission.kernel_cache import configure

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
