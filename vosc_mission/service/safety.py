"""Setpoint shaping applied to every planner output before it leaves the service (ENU).

Pure functions: speed clamp, acceleration (rate) clamp against the last sent setpoint,
and a geofence that limits the velocity towards each wall to what can still stop inside.
"""

from __future__ import annotations

import math

import numpy as np


def clamp_speed(v: np.ndarray, max_speed: float) -> np.ndarray:
    """v scaled down to norm max_speed (m/s) if faster; non-finite input gives zeros."""
    v = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(v)):
        return np.zeros(3)
    n = float(np.linalg.norm(v))
    return v * (max_speed / n) if n > max_speed > 0.0 else v


def clamp_accel(v: np.ndarray, v_prev: np.ndarray, dt: float, max_accel: float) -> np.ndarray:
    """v moved towards v_prev so that |v - v_prev| <= max_accel * dt (m/s^2, s)."""
    dv = np.asarray(v, float) - v_prev
    n = float(np.linalg.norm(dv))
    step = max_accel * max(dt, 0.0)
    return v_prev + dv * (step / n) if n > step else np.asarray(v, float)


def vertical_after_horizontal(v: np.ndarray, flown: np.ndarray, max_speed: float) -> np.ndarray:
    """v (ENU m/s) with its vertical part grown only as far as the flown horizontal speed
    leaves room under max_speed while that speed still lags above its command.

    PX4 changes vertical speed with thrust alone but horizontal speed only by tilting, so
    a command that trades horizontal for vertical speed is flown vertical first: on PX4
    SITL a dodge upwards at 1.9 m/s horizontal was flown at 2.17 m/s (1.08 x max_speed)
    before the horizontal slowed. A vertical command smaller than the flown one is kept."""
    v = np.asarray(v, float)
    flown = np.asarray(flown, float)
    if not np.all(np.isfinite(flown)):
        return v
    flown_h = math.hypot(flown[0], flown[1])
    if flown_h <= math.hypot(v[0], v[1]):
        return v  # the horizontal is not slowing down: nothing waits for it
    room = max(math.sqrt(max(max_speed * max_speed - flown_h * flown_h, 0.0)), abs(flown[2]))
    if abs(v[2]) <= room:
        return v
    out = v.copy()
    out[2] = math.copysign(room, v[2])
    return out


LIFTOFF_CLIMB = 0.6  # m/s, climb asked while landed: PX4 takes off only above ~0.3 m/s up


def liftoff(v: np.ndarray, max_speed: float) -> np.ndarray:
    """The setpoint (ENU) while the vehicle is on the ground: PX4 ignores horizontal
    setpoints there and lifts off only for a clear climb, so ask straight up, at least
    LIFTOFF_CLIMB (m/s) but never above max_speed, until the vehicle reports in air."""
    climb = min(max(float(v[2]), LIFTOFF_CLIMB), max_speed)
    return np.array([0.0, 0.0, climb])


GEOFENCE_REACTION_S = 0.2  # s, command-to-response delay assumed before braking starts


def clamp_geofence(
    v: np.ndarray, position: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_accel: float,
    velocity: np.ndarray | None = None,
) -> np.ndarray:
    """Per axis, limit the speed towards a wall so the vehicle can still stop inside it.

    The room to a wall, less the distance flown at the current `velocity` (m/s) during
    GEOFENCE_REACTION_S, must hold a stop at half of max_accel (m/s^2): v <= sqrt(a d).
    Outside the box the speed outwards is zero (only moving back in is allowed).
    """
    a = max(max_accel, 1e-3)
    cur = np.zeros(3) if velocity is None else np.asarray(velocity, float)
    react = GEOFENCE_REACTION_S
    room_hi = np.maximum(np.asarray(upper, float) - position - np.maximum(cur, 0.0) * react, 0.0)
    room_lo = np.maximum(position - np.asarray(lower, float) + np.minimum(cur, 0.0) * react, 0.0)
    return np.clip(v, -np.sqrt(a * room_lo), np.sqrt(a * room_hi))


def outside_by(position: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """How far (m) the position lies outside the box; 0 inside."""
    over = np.maximum(np.maximum(lower - position, position - upper), 0.0)
    return float(np.linalg.norm(over))


def yaw_from_heading(heading_enu_deg: float) -> float:
    """PX4 yaw (deg, 0 = north, clockwise) from an ENU heading (deg, 0 = east, counter-clockwise)."""
    return math.remainder(90.0 - heading_enu_deg, 360.0)
