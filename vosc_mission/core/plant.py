"""Point-mass vehicle plant shared by the simulator and the mock vehicle."""

from __future__ import annotations

import numpy as np


def point_mass_step(
    position: np.ndarray,
    velocity: np.ndarray,
    velocity_cmd: np.ndarray,
    dt: float,
    max_accel: float,
    lag: float = 0.1,
    accel_bias: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance a point mass tracking a velocity command by dt seconds.

    The acceleration is (v_cmd - v)/lag clipped to `max_accel` (m/s^2) in norm, plus an
    optional disturbance `accel_bias` (wind, m/s^2). Positions integrate the mean velocity,
    so the step is exact for constant acceleration. Returns (position, velocity, accel).
    """
    lag = max(lag, dt)
    accel = (np.asarray(velocity_cmd, float) - velocity) / lag
    norm = float(np.linalg.norm(accel))
    if norm > max_accel:
        accel = accel * (max_accel / norm)
    if accel_bias is not None:
        accel = accel + accel_bias
    new_velocity = velocity + accel * dt
    new_position = position + 0.5 * (velocity + new_velocity) * dt
    return new_position, new_velocity, accel
