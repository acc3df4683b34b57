"""Test oracles: the paper's closed forms as plain vectorised numpy.

The compiled kernels compute these in flight (docs/planner.md maps each equation to its
kernel function); these readable versions are only what the tests compare the kernels
and the planner with: the inflated radius (Eq. 7), the exact time to collision, the
roots of |v_obs + lambda e| = s (Eq. 16), the VOSC caps (Eqs. 23-26) and the
speed-preserving minimum deflection against one cone (Eqs. 11-17).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vosc_mission.core.cones import TINY
from vosc_mission.core.vosc import tangent_basis


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", x, x))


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
    var = np.add.reduce(np.matmul(s, u[:, :, None])[:, :, 0] * u, axis=1)  # u^T S u
    # fmax drops NaN and negatives (a -0.0 it may keep adds nothing to R); then +inf
    var = np.fmax(var, 0.0)
    if np.max(var) == np.inf:
        var[var == np.inf] = 0.0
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


def speed_roots(v_obs: np.ndarray, e: np.ndarray, speed) -> tuple[np.ndarray, np.ndarray]:
    """Both roots lambda of |v_obs + lambda e| = speed for unit e (Eq. 16 and its twin).

    Returns (lam (N, 2), ok (N, 2)): column 0 is the paper's root
    -|v_O| cos g + sqrt(s^2 - |v_O|^2 sin^2 g), column 1 the smaller one; ok means real
    and positive (the point lies on the generatrix, not behind the apex).
    """
    ae = np.einsum("...i,...i->...", v_obs, e)
    disc = ae * ae - np.einsum("...i,...i->...", v_obs, v_obs) + np.asarray(speed) ** 2
    real = disc >= 0.0
    root = np.sqrt(np.where(real, disc, 0.0))
    lam = np.stack([-ae + root, -ae - root], axis=-1)
    return lam, real[..., None] & (lam > 0.0)


@dataclass(frozen=True)
class Caps:
    """The four VOSC parameters per cone (Eqs. 23-26) plus the points behind them.

    r (T,) m/s = |AM|; azimuth, elevation (T,) rad of AM; half_size (T,) rad = angle(B,A,M);
    axis (T, 3) unit AM; b_point, c_point (T, 3) m/s: where the near/far in-plane
    generatrix meets the speed sphere; ok (T,): both points exist. When not ok (obstacle
    faster than the sphere along a generatrix) the cap falls back to axis = u, half_size =
    alpha and r = 0.
    """

    r: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    half_size: np.ndarray
    axis: np.ndarray
    b_point: np.ndarray
    c_point: np.ndarray
    ok: np.ndarray


def vosc_parameters(
    v_uav: np.ndarray, v_obs: np.ndarray, u: np.ndarray, alpha: np.ndarray, speed=None
) -> Caps:
    """VOSC caps on the sphere |v| = speed (default |v_uav|) for cones (v_obs, u, alpha)."""
    v_obs = np.asarray(v_obs, float).reshape(-1, 3)
    u = np.asarray(u, float).reshape(-1, 3)
    alpha = np.asarray(alpha, float).reshape(-1)
    v_uav = np.asarray(v_uav, float).reshape(3)
    s = float(np.linalg.norm(v_uav)) if speed is None else float(speed)
    w1, _ = tangent_basis(u, v_uav - v_obs)
    ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
    e_b, e_c = ca * u + sa * w1, ca * u - sa * w1
    lam_b, ok_b = speed_roots(v_obs, e_b, s)
    lam_c, ok_c = speed_roots(v_obs, e_c, s)
    b = v_obs + lam_b[:, 0:1] * e_b
    c = v_obs + lam_c[:, 0:1] * e_c
    ok = ok_b[:, 0] & ok_c[:, 0]
    m = 0.5 * (b + c)
    r = _norm(m)
    good = ok & (r > TINY)
    axis = np.where(good[:, None], m / np.maximum(r, TINY)[:, None], u)
    cos_h = np.einsum("ij,ij->i", b, axis) / max(s, TINY)
    half = np.where(good, np.arccos(np.clip(cos_h, -1.0, 1.0)), alpha)
    r = np.where(good, r, 0.0)
    az = np.arctan2(axis[:, 1], axis[:, 0])
    el = np.arctan2(axis[:, 2], np.hypot(axis[:, 0], axis[:, 1]))
    return Caps(r, az, el, half, axis, b, c, good)


def min_deflection_single(
    v_uav: np.ndarray, v_obs: np.ndarray, u: np.ndarray, alpha: np.ndarray, speed=None
) -> tuple[np.ndarray, np.ndarray]:
    """Speed-preserving velocity on the near generatrix, per cone (Eqs. 11-17).

    Returns (v_new (T, 3) m/s, side (T,)): side +1 near generatrix (point B), -1 the far
    one (point C) when the near root does not exist, 0 when neither exists (v_new is then
    v_uav unchanged and the caller must change speed).
    """
    caps = vosc_parameters(v_uav, v_obs, u, alpha, speed)
    v_uav = np.asarray(v_uav, float).reshape(3)
    s = float(np.linalg.norm(v_uav)) if speed is None else float(speed)
    w1, _ = tangent_basis(u, v_uav - v_obs)
    ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
    ok_b = speed_roots(v_obs, ca * u + sa * w1, s)[1][:, 0]
    ok_c = speed_roots(v_obs, ca * u - sa * w1, s)[1][:, 0]
    side = np.where(ok_b, 1, np.where(ok_c, -1, 0))
    v_new = np.where((side == 1)[:, None], caps.b_point,
                     np.where((side == -1)[:, None], caps.c_point, v_uav))
    return v_new, side
