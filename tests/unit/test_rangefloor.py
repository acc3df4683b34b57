"""The height above the ground from a downward range reading (core/rangefloor.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from vosc_mission.core.rangefloor import RangeParams, RangeReading, height_offset

P = RangeParams()


def _reading(distance: float, estimate: float, t: float = 10.0, lo: float = 0.0,
             hi: float = 100.0) -> RangeReading:
    return RangeReading(distance, lo, hi, estimate, t)


def test_a_current_reading_gives_measured_minus_estimated_height() -> None:
    assert height_offset(_reading(0.7, 1.2), 10.1, P) == pytest.approx(-0.5)
    assert height_offset(_reading(1.5, 1.2), 10.1, P) == pytest.approx(0.3)


@pytest.mark.parametrize(("reading", "now", "why"), [
    (None, 10.0, "no sensor"),
    (_reading(0.7, 1.2), 10.0 + P.max_age_s + 0.01, "too old"),
    (_reading(0.05, 1.2, lo=0.1), 10.1, "below the sensor's minimum"),
    (_reading(101.0, 99.0), 10.1, "beyond its maximum"),
    (_reading(12.0, 11.5), 10.1, "above max_height_m: the estimate serves"),
    (_reading(0.3, 3.0), 10.1, "2.7 m off the estimate: something below, not the floor"),
    (_reading(math.nan, 1.0), 10.1, "no distance"),
])
def test_readings_that_are_not_the_floor_are_not_used(reading, now, why) -> None:
    assert height_offset(reading, now, P) is None, why


@given(d=st.floats(0.0, 10.0), e=st.floats(-5.0, 15.0))
def test_an_offset_is_used_only_within_its_bound_and_then_exactly(d: float, e: float) -> None:
    got = height_offset(_reading(d, e), 10.0, P)
    if got is None:
        assert abs(d - e) > P.max_offset_m
    else:
        assert got == pytest.approx(d - e) and abs(got) <= P.max_offset_m
