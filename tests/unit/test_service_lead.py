"""The planning lead's percentile (service.deadline) is numpy's, for the deque it reads."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.service.deadline import percentile95


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 0.05), min_size=1, max_size=200))
def test_planning_lead_percentile_is_numpys(values: list[float]) -> None:
    assert percentile95(values) == pytest.approx(float(np.percentile(values, 95)), rel=1e-12,
                                                 abs=1e-15)


def test_known_percentiles() -> None:
    assert percentile95([3.0]) == 3.0
    assert percentile95(range(21)) == pytest.approx(19.0)  # rank 0.95 * 20 = 19
    assert percentile95([0.0, 1.0]) == pytest.approx(0.95)
