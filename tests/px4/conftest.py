"""Fixtures for flights on PX4 SITL: each test names its own instance (its own ports)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.px4.sitl import SKIP_REASON, Sitl, TruthRecorder, sitl_dir, sitl_starter


@pytest.fixture
def px4_sitl(tmp_path: Path) -> Iterator[Callable[[int], tuple[Sitl, TruthRecorder]]]:
    """`start(instance)` -> (running PX4 SITL, its truth recorder); `sitl.estimate` records
    PX4's local position from the GCS link (`start(instance, estimate=False)`: not, so the
    shared GCS port 14550 stays free). All stopped at the end, pass or fail. Skips where
    PX4 SITL is absent."""
    if sitl_dir() is None:
        pytest.skip(SKIP_REASON)
    with sitl_starter(tmp_path) as start:
        yield start
