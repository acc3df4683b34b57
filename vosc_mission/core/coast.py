"""Flying on the last obstacle picture after the perception is lost, and when to stop.

When the track feed goes silent the service does not land at once: a known obstacle may
be on its way through the column below the vehicle (seen in a mock flight: the vehicle
landed into an incoming obstacle, -0.37 m). It keeps planning for at most `max_s` seconds
on the last picture, predicted at constant velocity with a growing uncertainty, and ends
the mission as soon as the vehicle, held where it is or descending from there, stays
clear of every predicted obstacle for `horizon_s`. Pure: times are arguments (s), ENU m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vosc_mission.core.types import Obstacles


@dataclass(frozen=True)
class CoastParams:
    """max_s: longest coast (s; 0: none, end at once); horizon_s: how long the vehicle
    must stay clear, held or descending at descent_mps (m/s), for the coast to end;
    margin_m: clearance asked beyond the radii and three std devs of the picture's
    position now; accel_sigma: m/s^2 of unknown obstacle acceleration, the predicted
    position's std dev growing as accel_sigma t^2 / 2 (0.9 m after 3 s)."""

    max_s: float = 3.0
    horizon_s: float = 6.0
    descent_mps: float = 1.0
    margin_m: float = 1.0
    accel_sigma: float = 0.2
    samples: int = 61  # instants over horizon_s at which the clearance is tested


def predict(picture: Obstacles, dt: float, p: CoastParams) -> Obstacles:
    """The picture dt seconds after it was taken: moved at constant velocity, its
    position covariance grown by (accel_sigma dt^2 / 2)^2 per axis."""
    if len(picture) == 0:
        return picture
    dt = max(float(dt), 0.0)
    grow = (0.5 * p.accel_sigma * dt * dt) ** 2 * np.eye(3)
    cov = picture.covariance if picture.covariance is not None else np.zeros((len(picture), 3, 3))
    return Obstacles(picture.ids, picture.position + picture.velocity * dt, picture.velocity,
                     picture.radius, cov + grow[None])


def clear_to_stop(now: Obstacles, position: np.ndarray, body_radius: float,
                  p: CoastParams) -> bool:
    """True when the vehicle at `position`, held there or descending from it, keeps
    margin_m plus three std devs of the predicted position from every obstacle of the
    picture predicted to now (`predict`), flying on at constant velocity, for horizon_s."""
    if len(now) == 0:
        return True
    pos = np.asarray(position, float)
    ts = np.linspace(0.0, p.horizon_s, p.samples)  # (S,)
    obs = now.position[None] + now.velocity[None] * ts[:, None, None]  # (S, N, 3)
    held = np.tile(pos, (ts.size, 1))
    down = held - np.outer(ts, [0.0, 0.0, p.descent_mps])
    down[:, 2] = np.maximum(down[:, 2], min(pos[2], 0.0))  # a descent ends on the ground (z 0)
    sigma = np.sqrt(np.max(np.linalg.eigvalsh(now.covariance), axis=1))  # (N,)
    need = now.radius + body_radius + p.margin_m + 3.0 * sigma  # (N,)
    for path in (held, down):
        gap = np.linalg.norm(obs - path[:, None, :], axis=2)
        if np.any(gap < need[None]):
            return False
    return True
