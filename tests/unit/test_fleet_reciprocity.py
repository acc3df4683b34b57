"""Peers as cooperative obstacles: reciprocal velocity and right-hand tie-break, with
known answers from the VOSC avoidance itself (core.vosc.avoid on the apparent peers)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core.cones import relative_cones
from vosc_mission.core.types import Obstacles
from vosc_mission.core.vosc import avoid
from vosc_mission.fleet.reciprocity import (
    concat,
    cooperative_view,
    reciprocal_velocity,
    right_hand,
)

BODY = 0.3  # m, both vehicles
MARGIN = 0.1  # m
SPEED = 4.0  # m/s
GAP = 10.0  # m between the two vehicles


def _peer(pid: str, p, v) -> Obstacles:
    return Obstacles((pid,), np.array([p], float), np.array([v], float), np.array([BODY]))


def _choose(p, v, peer: Obstacles, share: float, tie_shift: float) -> np.ndarray:
    """The velocity VOSC picks for the vehicle at p flying v (its desired velocity too)."""
    seen = cooperative_view(p, v, peer, share, tie_shift)
    cones = relative_cones(p, v, seen, BODY, MARGIN, 0.0)
    return avoid(v, cones, SPEED).velocity


def _head_on(share: float, tie_shift: float):
    pa, va = np.array([0.0, 0.0, 10.0]), np.array([0.0, SPEED, 0.0])
    pb, vb = np.array([0.0, GAP, 10.0]), np.array([0.0, -SPEED, 0.0])
    new_a = _choose(pa, va, _peer("b", pb, vb), share, tie_shift)
    new_b = _choose(pb, vb, _peer("a", pa, va), share, tie_shift)
    return new_a, new_b, va, vb


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.acos(max(-1.0, min(1.0, c)))


def test_reciprocal_velocity_known_answers() -> None:
    va, vb = np.array([0.0, 4.0, 0.0]), np.array([0.0, -4.0, 0.0])
    assert np.allclose(reciprocal_velocity(va, vb, 0.5), 0.0)  # head-on: the midpoint
    assert np.allclose(reciprocal_velocity(va, vb, 1.0), vb)  # share 1: a plain VO
    assert np.allclose(reciprocal_velocity(va, vb, 0.25), [0.0, 2.0, 0.0])
    with pytest.raises(ValueError):
        reciprocal_velocity(va, vb, 0.0)


def test_head_on_each_deflects_by_half() -> None:
    """Half angle alpha of the cone: sharing, each turns by alpha; alone (share 1, the
    peer a plain obstacle at its own velocity) the same speed needs 2 alpha (isosceles
    triangle of apex -v, |v'| = |v|)."""
    radius = BODY + BODY + MARGIN
    alpha = math.asin(radius / GAP)
    a, b, va, vb = _head_on(0.5, 0.0)
    assert _angle(a, va) == pytest.approx(alpha, rel=0.02)
    assert _angle(b, vb) == pytest.approx(alpha, rel=0.02)
    alone, _, _, _ = _head_on(1.0, 0.0)
    assert _angle(alone, va) == pytest.approx(2.0 * alpha, rel=0.02)


def test_without_tie_break_both_turn_the_same_way() -> None:
    """The head-on tie of the core is world-fixed ("climb"): both climb, and the pair's
    relative velocity stays on the line between them."""
    a, b, _, _ = _head_on(0.5, 0.0)
    assert a[2] > 0.1 and b[2] > 0.1
    assert abs(a[0] - b[0]) < 1e-6 and abs(a[2] - b[2]) < 1e-6


def test_tie_break_passes_on_opposite_sides() -> None:
    """With the right-hand rule each turns to its own right: a (north-bound) east, b
    (south-bound) west; no one climbs, and the relative velocity leaves the cone."""
    a, b, va, vb = _head_on(0.5, 0.2)
    assert a[0] > 0.1 and b[0] < -0.1
    assert abs(a[2]) < 1e-6 and abs(b[2]) < 1e-6
    assert _angle(a, va) == pytest.approx(_angle(b, vb), abs=1e-9)  # mirrored: same share
    alpha = math.asin((2 * BODY + MARGIN) / GAP)
    assert _angle(a - b, np.array([0.0, GAP, 0.0])) >= alpha - 1e-3


vec = st.lists(st.floats(-50, 50), min_size=3, max_size=3).filter(
    lambda x: np.linalg.norm(x) > 1e-3)


@settings(max_examples=200, deadline=None)
@given(vec)
def test_right_hand_is_antisymmetric_unit_and_across(d) -> None:
    d = np.array(d, float)
    r = right_hand(d)[0]
    assert np.linalg.norm(r) == pytest.approx(1.0)
    assert abs(float(r @ d)) <= 1e-9 * np.linalg.norm(d)
    assert np.allclose(right_hand(-d)[0], -r)


@settings(max_examples=200, deadline=None)
@given(vec, vec, st.floats(0.0, 2.0), st.floats(0.0, 5.0), st.floats(0.05, 1.0))
def test_apparent_sphere_contains_the_true_one(p, q, tie, radius, share) -> None:
    p, q = np.array(p, float), np.array(q, float)
    peer = Obstacles(("b",), q[None], np.zeros((1, 3)), np.array([radius]))
    seen = cooperative_view(p, np.ones(3), peer, share, tie)
    shift = float(np.linalg.norm(seen.position[0] - q))
    if np.linalg.norm(p - q) > 1e-6:  # a peer at the vehicle's own position is not shifted
        assert shift == pytest.approx(tie, abs=1e-9)
    assert seen.radius[0] >= radius + shift - 1e-9
    assert np.allclose(seen.velocity[0], (1 - share) * np.ones(3))


def test_concat_keeps_order_and_fills_covariance() -> None:
    a = Obstacles(("o",), np.zeros((1, 3)), np.zeros((1, 3)), np.ones(1),
                  np.eye(3)[None] * 0.01)
    b = _peer("b", [1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    both = concat(a, b)
    assert both.ids == ("o", "b")
    assert both.covariance.shape == (2, 3, 3) and not both.covariance[1].any()
    assert concat(b, Obstacles.empty()) is b
