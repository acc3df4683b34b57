"""Peers as cooperative obstacles: the reciprocal velocity and the right-hand tie-break.

A peer enters a vehicle's planner as an ordinary obstacle (`Obstacles`), so the VOSC
planner is unchanged; only what it is told about the peer differs (docs/fleet.md):

- velocity: v' = (1 - share) v_self + share v_peer, the reciprocal velocity obstacle's
  apex (RVO, and ORCA's half-plane through (v_self + v_peer)/2 at share 0.5). If both take
  share 1/2 and choose velocities outside their apparent cones on the same side, their
  relative velocity leaves the true collision cone: each takes half the avoidance.
- tie-break: the peer is reported shifted by `tie_shift` m to the vehicle's left (left
  of the line of sight, about world up; about east when the peer is nearly straight
  above or below) with its radius grown by the same amount, so the apparent sphere
  contains the true one. The cone axis then leans left and a head-on velocity leaves it
  to the right; the peer, seeing the mirrored geometry, also turns to its own right: the
  two pass on opposite sides instead of both climbing. Deterministic, no jitter.

Pure: numpy in, numpy out. ENU, m, m/s.
"""

from __future__ import annotations

import numpy as np

from vosc_mission.core.types import Obstacles

SHARE = 0.5  # share of the avoidance a vehicle takes for each peer (ORCA's 1/2)
TIE_SHIFT = 0.2  # m, sideways shift (and radius growth) of a peer's apparent sphere
_UP = np.array([0.0, 0.0, 1.0])
_EAST = np.array([1.0, 0.0, 0.0])
_STEEP = 0.1  # |unit line of sight x up| below this: the peer is nearly above or below


def reciprocal_velocity(v_self: np.ndarray, v_peer: np.ndarray, share: float = SHARE) -> np.ndarray:
    """Apparent velocity (m/s) of a peer for a vehicle taking `share` in (0, 1] of the
    avoidance: (1 - share) v_self + share v_peer (share 1: the peer's own velocity, a
    plain velocity obstacle). v_peer (3,) or (N, 3)."""
    if not 0.0 < share <= 1.0:
        raise ValueError(f"share must be in (0, 1], got {share!r}")
    return (1.0 - share) * np.asarray(v_self, float) + share * np.asarray(v_peer, float)


def right_hand(line_of_sight: np.ndarray) -> np.ndarray:
    """Unit vectors (N, 3) to the right of each line of sight (N, 3) (from the vehicle to
    its peer): los x up, or los x east for a peer nearly above or below. Antisymmetric:
    right_hand(-d) = -right_hand(d), so two peers agree on which side each passes. A zero
    line of sight (a peer at the vehicle's own position) gives a zero vector."""
    d = np.asarray(line_of_sight, float).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    u = d / np.maximum(n, 1e-12)
    r = np.cross(u, _UP)
    steep = np.linalg.norm(r, axis=1) < _STEEP
    if steep.any():
        r[steep] = np.cross(u[steep], _EAST)
    return r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)


def cooperative_view(position: np.ndarray, velocity: np.ndarray, peers: Obstacles,
                     share: float = SHARE, tie_shift: float = TIE_SHIFT) -> Obstacles:
    """The peers as the vehicle at `position` (m) with `velocity` (m/s) should plan
    against them: reciprocal velocities and the right-hand tie-break (module docstring).
    Covariance passes through unchanged."""
    if len(peers) == 0:
        return peers
    p = np.asarray(position, float).reshape(3)
    right = right_hand(peers.position - p)
    return Obstacles(
        peers.ids,
        peers.position - tie_shift * right,
        reciprocal_velocity(velocity, peers.velocity, share),
        peers.radius + tie_shift,
        peers.covariance,
    )


def concat(a: Obstacles, b: Obstacles) -> Obstacles:
    """Both batches in one (covariance kept when either has one; zeros for the other)."""
    if len(b) == 0:
        return a
    if len(a) == 0:
        return b
    cov = None
    if a.covariance is not None or b.covariance is not None:
        cov = np.concatenate([np.zeros((len(x), 3, 3)) if x.covariance is None else x.covariance
                              for x in (a, b)])
    return Obstacles(a.ids + b.ids, np.vstack([a.position, b.position]),
                     np.vstack([a.velocity, b.velocity]),
                     np.concatenate([a.radius, b.radius]), cov)
