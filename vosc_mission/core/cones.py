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
from vosc_mission.core.vosc_kernel import relative_cones_k

TINY = 1e-12  # m or m/s: below this a length counts as zero
_new = object.__new__
NO_COV = np.zeros((1, 3, 3))  # placeholder covariance for the kernels when there is none


def risk_quantile(risk: float) -> float:
    """z_(1-eps), the standard normal quantile for allowed risk eps (clipped to [1e-12, 0.5])."""
    eps = min(max(float(risk), 1e-12), 0.5)
    return max(NormalDist().inv_cdf(1.0 - eps), 0.0)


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
    return cones_of(position, velocity, obstacles.position, obstacles.velocity,
                    obstacles.radius, obstacles.covariance, body_radius, margin, z,
                    sensing_range, horizon)


def _empty_cones(d: np.ndarray, v_rel: np.ndarray, v_obs: np.ndarray) -> Cones:
    """Cones of no obstacle: d, v_rel (0, 3), v_obs as given, empty float / bool fields."""
    c = _new(Cones)
    e = np.empty
    c.__dict__.update(d=d, dist=e(0), u=e((0, 3)), radius=e(0), v_obs=v_obs, v_rel=v_rel,
                      alpha=e(0), beta=e(0), ttc=e(0), inside=e(0, bool),
                      in_range=e(0, bool), approaching=e(0, bool), threat=e(0, bool))
    return c


def cones_of(
    position: np.ndarray,
    velocity: np.ndarray,
    obs_position: np.ndarray,
    obs_velocity: np.ndarray,
    obs_radius: np.ndarray,
    covariance: np.ndarray | None,
    body_radius: float,
    margin: float,
    z: float,
    sensing_range: float = np.inf,
    horizon: float = np.inf,
) -> Cones:
    """relative_cones of the obstacles given as arrays: centres (N, 3) m, velocities (N, 3)
    m/s, radii (N,) m, relative-position covariances (N, 3, 3) m^2 or None.

    One pass of the compiled `core.vosc_kernel.relative_cones_k` (the formulas above,
    per obstacle; ~45 numpy calls cost ~30 us, the kernel a few)."""
    p = np.asarray(position, float).reshape(3)
    v = np.asarray(velocity, float).reshape(3)
    if len(obs_radius) == 0:  # nothing sensed: the same empty fields, ~1 us
        return _empty_cones(obs_position - p, v - obs_velocity, obs_velocity)
    has_cov = covariance is not None
    cov = np.ascontiguousarray(covariance, float).reshape(-1, 3, 3) if has_cov else NO_COV
    (d, dist, u, radius, v_rel, alpha, beta, ttc, inside, in_range, approaching,
     threat) = relative_cones_k(
        p, v, np.ascontiguousarray(obs_position, float),
        np.ascontiguousarray(obs_velocity, float), np.ascontiguousarray(obs_radius, float),
        cov, has_cov, float(body_radius + margin), float(z), float(sensing_range),
        float(horizon), True)
    # the frozen dataclass's __init__ (13 object.__setattr__ calls) costs ~2 us: same object
    c = _new(Cones)
    c.__dict__.update(d=d, dist=dist, u=u, radius=radius, v_obs=obs_velocity, v_rel=v_rel,
                      alpha=alpha, beta=beta, ttc=ttc, inside=inside, in_range=in_range,
                      approaching=approaching, threat=threat)
    return c
