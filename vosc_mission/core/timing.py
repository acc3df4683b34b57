"""Time parametrisation of a geometric path: speed profile along arc length.

Pure functions on a sampled path (arc length s_i in m, curvature kappa_i in 1/m).
The profile is the classic forward/backward pass with a friction-circle split of the
acceleration budget: normal acceleration kappa v^2 and tangential acceleration dv/dt share
|a| <= a_max. Between two samples the tangential acceleration is constant (v^2 linear in s),
so time follows exactly: dt = 2 ds / (v_i + v_(i+1)).
"""

from __future__ import annotations

import numpy as np

#: Fraction of the acceleration budget the speed cap v <= sqrt(NORMAL_SHARE a / kappa) may
#: spend on the normal (centripetal) part; the rest (>= sqrt(1 - 0.8^2) = 60 %) stays
#: available for braking and accelerating in curves.
NORMAL_SHARE = 0.8


def curvature_speed_cap(kappa: np.ndarray, max_speed: float, max_accel: float) -> np.ndarray:
    """Speed cap (m/s) per sample: min(max_speed, sqrt(NORMAL_SHARE * max_accel / kappa))."""
    kappa = np.asarray(kappa, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.sqrt(NORMAL_SHARE * max_accel / kappa)
    cap = np.where(np.isfinite(cap), cap, np.where(kappa > 0, 0.0, max_speed))
    return np.minimum(cap, max_speed)


def speed_profile(
    ds: np.ndarray,
    kappa: np.ndarray,
    v_cap: np.ndarray,
    max_accel: float,
    v_start: float = 0.0,
    v_end: float = 0.0,
) -> np.ndarray:
    """Speeds (m/s) at the G samples of a path, within caps and the acceleration budget.

    ds: (G-1,) arc length between samples (m); kappa: (G,) curvature bound around each sample
    (1/m); v_cap: (G,) speed caps (m/s). On each interval the tangential acceleration is
    limited to sqrt(a_max^2 - (kappa_int v_int^2)^2) with kappa_int and v_int the larger of
    the two samples' curvature and cap, so |a| <= a_max holds on the samples' curvature.
    """
    ds = np.asarray(ds, float)
    v_cap = np.asarray(v_cap, float).copy()
    n = v_cap.size
    v_cap[0] = min(v_cap[0], v_start)
    v_cap[-1] = min(v_cap[-1], v_end)
    if n == 1:
        return v_cap
    k_int = np.maximum(kappa[:-1], kappa[1:])
    v_int = np.maximum(v_cap[:-1], v_cap[1:])
    a_normal = k_int * v_int**2
    a_tan = np.sqrt(np.maximum(max_accel**2 - a_normal**2, 0.0))
    # The caps already keep a_normal <= NORMAL_SHARE * a_max on the samples; keep a floor so
    # a rounding excess never freezes the profile.
    a_tan = np.maximum(a_tan, np.sqrt(1.0 - NORMAL_SHARE**2) * max_accel * 0.999)
    reach = 2.0 * a_tan * ds
    v = v_cap.tolist()
    reach_l = reach.tolist()
    for i in range(n - 1):  # forward: accelerate
        nxt = (v[i] * v[i] + reach_l[i]) ** 0.5
        if nxt < v[i + 1]:
            v[i + 1] = nxt
    for i in range(n - 2, -1, -1):  # backward: brake
        prv = (v[i + 1] * v[i + 1] + reach_l[i]) ** 0.5
        if prv < v[i]:
            v[i] = prv
    return np.asarray(v)


def times_from_profile(ds: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample times t_i (s, t_0 = 0) and per-interval tangential accelerations (m/s^2).

    Constant tangential acceleration between samples: dt = 2 ds / (v_i + v_(i+1)).
    """
    ds = np.asarray(ds, float)
    v = np.asarray(v, float)
    vsum = v[:-1] + v[1:]
    dt = np.where(ds > 0.0, 2.0 * ds / np.maximum(vsum, 1e-12), 0.0)
    t = np.concatenate(([0.0], np.cumsum(dt)))
    with np.errstate(divide="ignore", invalid="ignore"):
        acc = np.where(dt > 0.0, (v[1:] - v[:-1]) / dt, 0.0)
    return t, acc
