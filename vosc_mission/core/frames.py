"""The one place for frame conversions: local ENU (missions, planner) <-> local NED (PX4)."""

from __future__ import annotations

import math

import numpy as np

_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """ENU (x east, y north, z up) vector(s) (..., 3) -> NED (north, east, down)."""
    return np.asarray(v, dtype=float) @ _SWAP.T


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """NED vector(s) (..., 3) -> ENU. The swap is its own inverse."""
    return np.asarray(v, dtype=float) @ _SWAP.T


def cov_enu_to_ned(cov: np.ndarray) -> np.ndarray:
    """Covariance(s) (..., 3, 3) from ENU to NED (and back: the map is an involution)."""
    return _SWAP @ np.asarray(cov, dtype=float) @ _SWAP.T


def cov_ned_to_enu(cov: np.ndarray) -> np.ndarray:
    """Covariance(s) (..., 3, 3) from NED to ENU (the same involution)."""
    return cov_enu_to_ned(cov)


def yaw_ned_deg_from_enu_velocity(v_enu: np.ndarray, fallback_deg: float = 0.0) -> float:
    """PX4 yaw in degrees (0 = north, 90 = east) pointing along an ENU velocity.

    Returns `fallback_deg` when the horizontal speed is under 0.1 m/s (yaw undefined).
    """
    east, north = float(v_enu[0]), float(v_enu[1])
    if math.hypot(east, north) < 0.1:
        return fallback_deg
    return math.degrees(math.atan2(east, north))
