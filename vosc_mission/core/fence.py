"""The geofence as the vehicle is kept in it: the box its centre may use and the speed
towards each wall from which it can still stop inside. The service's setpoint step
enforces both; the planners plan inside the box. Pure; ENU, m, m/s, m/s^2, s.
"""

from __future__ import annotations

import numpy as np

# m kept between the body and the geofence's floor, beyond the body radius: PX4's height
# estimate wanders from the truth (0.25 m std dev on SIH, correlated over seconds; 0.4-0.6 m
# seen within a flight). On PX4 SITL, with the centre allowed down to the fence's floor,
# the indoor room's vehicle sat on the floor by SIH's truth, stuck, and was hit by an
# obstacle; with 0.3 m it still touched the floor in 3 of 6 flights.
FLOOR_MARGIN_M = 0.5
GEOFENCE_REACTION_S = 0.2  # s, command-to-response delay assumed before braking starts

Box = tuple[np.ndarray, np.ndarray]  # (lower, upper) ENU m


def keep_in_box(geofence: Box | None, body_radius: float) -> Box | None:
    """The box (ENU m) the vehicle's centre is kept in: the geofence less the body radius
    on every side and FLOOR_MARGIN_M more above its floor; an axis too short for that
    keeps its middle."""
    if geofence is None:
        return None
    lower, upper = (np.asarray(b, float) for b in geofence)
    lo = lower + body_radius + np.array([0.0, 0.0, FLOOR_MARGIN_M])
    hi = upper - body_radius
    mid = 0.5 * (lower + upper)
    return np.where(lo <= hi, lo, mid), np.where(lo <= hi, hi, mid)


def wall_speed_bounds(position: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                      max_accel: float, velocity: np.ndarray | None = None) -> Box:
    """Per axis, the velocity bounds (lo <= 0 <= hi, m/s) from which the vehicle can
    still stop inside the box: the room to a wall, less the distance flown at the
    current `velocity` during GEOFENCE_REACTION_S, must hold a stop at half of max_accel,
    |v| <= sqrt(a d). Outside the box the speed outwards is zero."""
    a = max(max_accel, 1e-3)
    cur = np.zeros(3) if velocity is None else np.asarray(velocity, float)
    react = GEOFENCE_REACTION_S
    room_hi = np.maximum(np.asarray(upper, float) - position - np.maximum(cur, 0.0) * react, 0.0)
    room_lo = np.maximum(position - np.asarray(lower, float) + np.minimum(cur, 0.0) * react, 0.0)
    return -np.sqrt(a * room_lo), np.sqrt(a * room_hi)


def outside_box(points: np.ndarray, box: Box) -> float:
    """How far (m) the farthest of `points` (..., 3) lies outside the box; 0 inside."""
    lo, hi = box
    over = np.maximum(np.maximum(lo - points, points - hi), 0.0)
    return float(np.sqrt(np.einsum("...i,...i->...", over, over)).max(initial=0.0))
