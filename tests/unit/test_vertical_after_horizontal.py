"""safety.vertical_after_horizontal: PX4 flies vertical changes before horizontal ones, so
a vertical command grows only as the flown horizontal speed leaves room under max_speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vosc_mission.service.safety import vertical_after_horizontal

S = 2.0  # m/s, max_speed


def test_a_dodge_upwards_waits_for_the_horizontal_to_slow() -> None:
    # PX4 SITL, indoor seed 20: flown (1.41, 1.24, -0.08), commanded (1.27, 1.12, 0.93)
    out = vertical_after_horizontal(np.array([1.27, 1.12, 0.93]), np.array([1.41, 1.24, -0.08]), S)
    np.testing.assert_allclose(out[:2], [1.27, 1.12])
    assert out[2] == pytest.approx(math.sqrt(S * S - 1.41**2 - 1.24**2))
    # once the horizontal has slowed to its command, the whole climb is let through
    out = vertical_after_horizontal(np.array([1.27, 1.12, 0.93]), np.array([1.27, 1.12, 0.5]), S)
    np.testing.assert_allclose(out, [1.27, 1.12, 0.93])


def test_nothing_changes_when_the_horizontal_is_not_slowing() -> None:
    v = np.array([1.5, 0.0, 1.3])
    np.testing.assert_allclose(vertical_after_horizontal(v, np.array([1.0, 0.0, 0.0]), S), v)
    np.testing.assert_allclose(vertical_after_horizontal(v, np.array([np.nan, 0, 0]), S), v)


def test_a_vertical_already_flown_is_not_cut() -> None:
    out = vertical_after_horizontal(np.array([1.0, 0.0, -1.2]), np.array([2.0, 0.0, -1.0]), S)
    assert out[2] == pytest.approx(-1.0)  # no room at 2 m/s horizontal: the flown 1.0 m/s stays


vec = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array)


@given(v=vec, flown=vec)
def test_only_the_vertical_shrinks_keeping_its_sign(v: np.ndarray, flown: np.ndarray) -> None:
    out = vertical_after_horizontal(v, flown, S)
    np.testing.assert_array_equal(out[:2], v[:2])
    assert abs(out[2]) <= abs(v[2]) + 1e-12
    assert out[2] == 0.0 or math.copysign(1.0, out[2]) == math.copysign(1.0, v[2])
    if abs(out[2]) < abs(v[2]):  # cut: to the room left, or to the vertical already flown
        room = math.sqrt(max(S * S - flown[0] ** 2 - flown[1] ** 2, 0.0))
        assert abs(out[2]) == pytest.approx(max(room, abs(flown[2])))
