"""Fixtures for flights on PX4 SITL: each test names its own instance (its own ports)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.px4.sitl import (
    GCS_PORT,
    SKIP_REASON,
    EstimateRecorder,
    Sitl,
    TruthRecorder,
    sitl_dir,
    start_sitl,
)


@pytest.fixture
def px4_sitl(tmp_path: Path) -> Iterator[Callable[[int], tuple[Sitl, TruthRecorder]]]:
    """`start(instance)` -> (running PX4 SITL, its truth recorder); `sitl.estimate` records
    PX4's local position from the GCS link (`start(instance, estimate=False)`: not, so the
    shared GCS port 14550 stays free). All stopped at the end, pass or fail. Skips where
    PX4 SITL is absent."""
    if sitl_dir() is None:
        pytest.skip(SKIP_REASON)
    started: list[tuple[Sitl, TruthRecorder]] = []

    def start(instance: int, estimate: bool = True) -> tuple[Sitl, TruthRecorder]:
        truth = TruthRecorder(19410 + instance)
        try:
            sitl = start_sitl(tmp_path / f"px4-{instance}", instance)
        except Exception:
            truth.close()
            raise
        started.append((sitl, truth))
        if estimate:
            sitl.estimate = EstimateRecorder(GCS_PORT, sysid=instance + 1)
        assert truth.wait_for_samples(5, 15.0), "no HIL_STATE_QUATERNION from SIH"
        return sitl, truth

    try:
        yield start
    finally:
        for sitl, truth in started:
            sitl.stop()
            truth.close()
            if sitl.estimate is not None:
                sitl.estimate.close()
