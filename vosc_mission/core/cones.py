"""Relative collision cones (RCC, paper Sec. II-B) for N obstacles at once.

All arrays are batches over obstacles: positions/velocities (N, 3) in m and m/s (ENU),
radii (N,) in m, angles in rad, times in s. Nothing here divides by zero or returns NaN:
degenerate inputs (zero relative velocity, obstacle centre on the vehicle, coincident
obstacles) get defined values documented per field. Positions, velocities and radii must
be finite (VoscPlanner drops obstacles that are not); a non-finite or negative projected
covariance counts as no inflation.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from vosc_mission.core.types import Obstacles

TINY = 1e-12  # m or m/s: below this a length counts as zero
_UP = np.array([0.0, 0.0, 1.0])


def risk_quantile(risk: float) -> float:
    """z_(1-eps), the standard normal quantile for allowed risk eps (clipped to [1e-12, 0.5])."""
    eps = min(max(float(risk), 1e-12), 0.5)
    return max(NormalDist().inv_cdf(1.0 - eps), 0.0)


def inflated_radius(
    radius: np.ndarray, u: np.ndarray, covariance: np.ndarray | None, z: float
) -> np.ndarray:
    """Eq. 7: R~ = R + z * sigma_n with sigma_n^2 = u^T S u (m).

    `radius` (N,) expanded radius R, `u` (N, 3) unit line of sight, `covariance` (N, 3, 3)
    relative-position covariance in m^2 or None (no inflation). Non-finite or negative
    projected variances count as zero.
    """
    radius = np.asarray(radius, float)
    if covariance is None or z <= 0.0 or len(radius) == 0:
        return radius
    s = np.asarray(covariance, float).reshape(-1, 3, 3)
    var = (np.matmul(s, u[:, :, None])[:, :, 0] * u).sum(axis=1)  # u^T S u
    var = np.where(np.isfinite(var) & (var > 0.0), var, 0.0)
    return radius + z * np.sqrt(var)


def time_to_collision(d: np.ndarray, v_rel: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Exact time (s) until the relative ray p + v_rel t first touches the sphere |x - d| = R.

    `d` (N, 3) obstacle centre minus vehicle position, `v_rel` (N, 3) vehicle minus
    obstacle velocity, `radius` (N,). 0 when already inside (|d| <= R); inf when the ray
    misses, recedes or v_rel = 0.
    """
    b = np.einsum("ij,ij->i", d, v_rel)
    a = np.einsum("ij,ij->i", v_rel, v_rel)
    c = np.einsum("ij,ij->i", d, d) - radius * radius
    disc = b * b - a * c
    hit = (b > 0.0) & (disc >= 0.0) & (a > TINY * TINY)
    # Stable root form: t = c / (b + sqrt(disc)) (avoids cancellation for grazing rays).
    denom = np.where(hit, b + np.sqrt(np.where(hit, disc, 0.0)), 1.0)
    ttc = np.where(hit, np.maximum(c, 0.0) / denom, np.inf)
    return np.where(c <= 0.0, 0.0, ttc)


@dataclass(frozen=True)
class Cones:
    """Relative collision cones of N obstacles seen from one vehicle state.

    d (N,3) m: obstacle centre - vehicle position. dist (N,) m: |d|. u (N,3): d/|d|; when
    |d| = 0 the tie-break u = (0, 0, -1) (escape climbs). radius (N,) m: inflated R~.
    v_obs (N,3) m/s, v_rel (N,3) m/s: vehicle - obstacle velocity. alpha (N,) rad: half
    cone angle asin(R~/|d|), pi/2 when inside. beta (N,) rad: angle(v_rel, u), pi when
    v_rel = 0. ttc (N,) s: exact time to collision (inf if none, 0 inside). inside (N,):
    |d| <= R~. in_range, approaching (v_rel . u > 0), threat: in range, outside, approaching,
    beta < alpha and ttc <= horizon.
    """

    d: np.ndarray
    dist: np.ndarray
    u: np.ndarray
    radius: np.ndarray
    v_obs: np.ndarray
    v_rel: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    ttc: np.ndarray
    inside: np.ndarray
    in_range: np.ndarray
    approaching: np.ndarray
    threat: np.ndarray

    def __len__(self) -> int:
        return len(self.dist)

    def take(self, index: np.ndarray) -> Cones:
        """The cones at `index` (boolean mask or integer indices)."""
        return Cones(**{k: getattr(self, k)[index] for k in self.__dataclass_fields__})


def relative_cones(
    position: np.ndarray,
    velocity: np.ndarray,
    obstacles: Obstacles,
    body_radius: float,
    margin: float,
    z: float,
    sensing_range: float = np.inf,
    horizon: float = np.inf,
) -> Cones:
    """Cones of every obstacle for the vehicle at `position` (3,) m with `velocity` (3,) m/s.

    Expanded radius R = obstacle radius + body_radius + margin (m), inflated by Eq. 7 with
    quantile `z` (see risk_quantile) when the obstacles carry a covariance. Obstacles
    farther than `sensing_range` (m, centre distance) or whose time to collision exceeds
    `horizon` (s) are never threats.
    """
    p = np.asarray(position, float).reshape(3)
    v = np.asarray(velocity, float).reshape(3)
    d = obstacles.position - p
    dd = (d * d).sum(axis=1)
    dist = np.sqrt(dd)
    on_top = dist <= TINY
    if on_top.any():
        u = d / np.where(on_top, 1.0, dist)[:, None]
        u[on_top] = -_UP
    else:
        u = d / dist[:, None]
    radius = np.maximum(np.asarray(obstacles.radius, float), 0.0) + (body_radius + margin)
    radius = inflated_radius(radius, u, obstacles.covariance, z)
    v_obs = obstacles.velocity
    v_rel = v - v_obs
    a = (v_rel * v_rel).sum(axis=1)
    speed_rel = np.sqrt(a)
    moving = speed_rel > TINY
    vu = (v_rel * u).sum(axis=1)
    cos_b = vu / np.where(moving, speed_rel, 1.0)
    beta = np.where(moving, np.arccos(np.minimum(np.maximum(cos_b, -1.0), 1.0)), np.pi)
    inside = dist <= radius
    alpha = np.where(inside, 0.5 * np.pi,
                     np.arcsin(np.minimum(radius / np.where(inside, 1.0, dist), 1.0)))
    # exact time to collision (same as time_to_collision, sharing the dot products)
    b = (d * v_rel).sum(axis=1)
    c = dd - radius * radius
    disc = b * b - a * c
    hit = (b > 0.0) & (disc >= 0.0) & moving
    ttc = np.where(hit, np.maximum(c, 0.0) / np.where(hit, b + np.sqrt(np.maximum(disc, 0.0)),
                                                     1.0), np.inf)
    ttc[c <= 0.0] = 0.0
    in_range = dist <= sensing_range
    approaching = moving & (cos_b > 0.0)
    threat = in_range & ~inside & approaching & (beta < alpha) & (ttc <= horizon)
    return Cones(d, dist, u, radius, v_obs, v_rel, alpha, beta, ttc, inside, in_range,
                 approaching, threat)
