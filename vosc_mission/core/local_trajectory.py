"""`local_bspline`: a short cubic B-spline in time for replanning, from the current state
through insertion point(s) to a rejoin point on the global trajectory, position and
velocity continuous at both ends, duration chosen so the limits hold. ENU, m, s."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from vosc_mission.core.bspline_basis import (
    DEGREE,
    BSpline,
    cox_de_boor,
    curvature,
    open_uniform_knots,
)
from vosc_mission.core.global_trajectory import (
    as_times,
    check_limits,
    scalar_or_array,
)


@dataclass
class LocalTrajectory:
    """Cubic B-spline in time from the current state back onto the global trajectory.

    `spline` is parametrised by sigma = t / h (h = duration / intervals, s) on
    [0, intervals]; position(t) = C(t/h), velocity = C'(t/h)/h, acceleration = C''/h^2.
    `via_times` (s) are when the via (insertion) points are passed. `feasible` is False
    when no duration up to the search limit kept |v| <= max_speed and |a| <= max_accel
    (the least violating duration is then used).
    """

    spline: BSpline
    duration: float
    via_times: np.ndarray
    feasible: bool
    max_speed: float
    max_accel: float
    _d1: BSpline = field(repr=False, default=None)  # type: ignore[assignment]
    _d2: BSpline = field(repr=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self._d1 = self.spline.derivative()
        self._d2 = self.spline.derivative(2)

    @property
    def _h(self) -> float:
        lo, hi = self.spline.domain
        return self.duration / (hi - lo)

    @property
    def goal(self) -> np.ndarray:
        """Rejoin point (3,), m."""
        return self.spline.control[-1].copy()

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """Position (m) at time t (s) since the start of the local trajectory."""
        if np.ndim(t) == 0:
            tc = min(max(float(t), 0.0), self.duration)
            return np.array(self.spline.point(tc / self._h))
        tt, scalar = as_times(t, self.duration)
        return scalar_or_array(self.spline(tt / self._h), scalar)

    def velocity(self, t: np.ndarray | float) -> np.ndarray:
        """Velocity (m/s) at time t (s)."""
        if np.ndim(t) == 0:
            tc, h = min(max(float(t), 0.0), self.duration), self._h
            return np.array(self._d1.point(tc / h)) / h
        tt, scalar = as_times(t, self.duration)
        return scalar_or_array(self._d1(tt / self._h) / self._h, scalar)

    def acceleration(self, t: np.ndarray | float) -> np.ndarray:
        """Acceleration (m/s^2) at time t (s)."""
        if np.ndim(t) == 0:
            tc, h = min(max(float(t), 0.0), self.duration), self._h
            return np.array(self._d2.point(tc / h)) / (h * h)
        tt, scalar = as_times(t, self.duration)
        return scalar_or_array(self._d2(tt / self._h) / self._h**2, scalar)

    def curvature(self, t: np.ndarray | float) -> np.ndarray:
        """Curvature (1/m) at time t (s)."""
        tt, scalar = as_times(t, self.duration)
        k = curvature(self._d1(tt / self._h), self._d2(tt / self._h))
        return k[0] if scalar else k

    @property
    def arc_length(self) -> float:
        """Path length (m), by dense sampling."""
        lo, hi = self.spline.domain
        p = self.spline(np.linspace(lo, hi, 64 * int(round(hi - lo)) + 1))
        return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


@functools.lru_cache(maxsize=16)
def _local_matrices(n_int: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(knots, inverse constraint matrix, C' basis at 3 nodes per interval, C'' basis at knots)
    for a local spline with n_int intervals in sigma (cached: they depend on n_int only).

    Constraint rows: C(0), C'(0), C(1..n_int-1), C'(n_int), C(n_int). The limit checks use
    C' on each interval as a quadratic A + B x + C x^2 (x in [0, 1]): the speed maximum is
    at an end or at a real root of d|C'|^2/dx (a cubic); C'' is linear, so |acceleration|
    peaks at the knots. Both checks are exact.
    """
    knots = open_uniform_knots(n_int)
    n = n_int + 3
    sig_nodes = np.arange(n_int + 1, dtype=float)
    colloc = cox_de_boor(knots, DEGREE, sig_nodes)
    eye = BSpline(knots, np.eye(n))
    d_ends = eye.derivative()(np.array([0.0, float(n_int)]))
    a = np.vstack((colloc[:1], d_ends[:1], colloc[1:-1], d_ends[1:], colloc[-1:]))
    nodes3 = (np.arange(n_int)[:, None] + np.array([0.0, 0.5, 1.0])[None]).ravel()
    bd1 = eye.derivative()(nodes3)  # (3 J, n)
    bd2 = eye.derivative(2)(sig_nodes)  # (J + 1, n)
    for arr in (knots, bd1, bd2):
        arr.setflags(write=False)
    a_inv = np.linalg.inv(a)
    a_inv.setflags(write=False)
    return knots, a_inv, bd1, bd2


def local_bspline(
    position: np.ndarray,
    velocity: np.ndarray,
    via: np.ndarray,
    rejoin_position: np.ndarray,
    rejoin_velocity: np.ndarray,
    max_speed: float,
    max_accel: float,
    duration: float | None = None,
) -> LocalTrajectory:
    """Local replanning trajectory (ENU m, m/s, s).

    A clamped uniform cubic B-spline in time with K+1 equal intervals (K = number of via
    points): C(0) = position, C'(0) = velocity, C(t_j) = via[j] at the interior knots
    t_j = j T/(K+1), C(T) = rejoin_position, C'(T) = rejoin_velocity (pass the global
    trajectory's state at the rejoin time). via: (3,) one insertion point, (K, 3), or (0, 3).

    Without `duration` the shortest T from a geometric grid (starting at the polyline
    length / max_speed and the velocity change / max_accel) is used whose speed stays
    <= max(max_speed, |velocity|, |rejoin_velocity|) and acceleration <= max_accel; a fixed
    `duration` (s) is taken as given and only reported through `.feasible`.
    """
    check_limits(max_speed, max_accel)
    p0 = np.asarray(position, float).reshape(3)
    v0 = np.asarray(velocity, float).reshape(3)
    pr = np.asarray(rejoin_position, float).reshape(3)
    vr = np.asarray(rejoin_velocity, float).reshape(3)
    vias = np.asarray(via, float).reshape(-1, 3)
    for name, arr in (("position", p0), ("velocity", v0), ("via", vias),
                      ("rejoin_position", pr), ("rejoin_velocity", vr)):  # fmt: skip
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"local_bspline: {name} is not finite")
    k = vias.shape[0]
    n_int = k + 1
    knots, a_inv, bd1, bd2 = _local_matrices(n_int)
    zero = np.zeros((1, 3))
    b0 = np.vstack((p0[None], zero, vias, zero, pr[None]))  # position part
    b1 = np.vstack((zero, v0[None], np.zeros((k, 3)), vr[None], zero))  # times h
    x = a_inv @ b0
    y = a_inv @ b1
    vx = (bd1 @ x).reshape(n_int, 3, 3)  # velocity(h) = vx / h + vy at x = 0, 0.5, 1
    vy = (bd1 @ y).reshape(n_int, 3, 3)
    ax, ay = bd2 @ x, bd2 @ y  # acceleration(h) = ax / h^2 + ay / h
    v_allow = max(max_speed, float(np.linalg.norm(v0)), float(np.linalg.norm(vr))) * (1 + 1e-9)

    def violation(h: np.ndarray) -> np.ndarray:
        """max(speed / allowed, |accel| / max_accel) for each knot spacing h (s), exact."""
        hv = h[:, None, None, None]
        q = vx[None] / hv + vy[None]  # (H, J, 3 nodes, 3)
        q0, qh, q1 = q[:, :, 0], q[:, :, 1], q[:, :, 2]
        ca, cb, cc = q0, -3 * q0 + 4 * qh - q1, 2 * q0 - 4 * qh + 2 * q1
        c3 = 2 * np.sum(cc * cc, axis=-1)
        c2 = 3 * np.sum(cb * cc, axis=-1)
        c1 = np.sum(cb * cb, axis=-1) + 2 * np.sum(ca * cc, axis=-1)
        c0 = np.sum(ca * cb, axis=-1)
        scale = np.sum(ca * ca + cb * cb, axis=-1) + c3
        cubic = c3 > 1e-12 * np.maximum(scale, 1e-300)
        den = np.where(cubic, c3, 1.0)
        comp = np.zeros(c3.shape + (3, 3))
        comp[..., 0, 0], comp[..., 0, 1], comp[..., 0, 2] = -c2 / den, -c1 / den, -c0 / den
        comp[..., 1, 0] = comp[..., 2, 1] = 1.0
        comp = np.where(cubic[..., None, None], comp, 0.0)
        roots = np.clip(np.linalg.eigvals(comp).real, 0.0, 1.0)  # (H, J, 3)
        xs = np.concatenate((np.zeros(c3.shape + (1,)), np.ones(c3.shape + (1,)), roots), -1)
        vel = (ca[..., None, :] + cb[..., None, :] * xs[..., None]
               + cc[..., None, :] * xs[..., None] ** 2)  # fmt: skip
        spd = np.linalg.norm(vel, axis=-1).max(axis=(1, 2))
        acc = np.linalg.norm(ax[None] / hv[..., 0] ** 2 + ay[None] / hv[..., 0], axis=2).max(1)
        return np.maximum(spd / v_allow, acc / (max_accel * (1 + 1e-9)))

    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"local_bspline: duration must be finite and > 0, got {duration}")
        h_best = duration / n_int
        feasible = bool(violation(np.array([h_best]))[0] <= 1.0)
    else:
        poly = np.vstack((p0[None], vias, pr[None]))
        length = float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1)))
        t_min = max(length / max_speed, float(np.linalg.norm(vr - v0)) / max_accel, 1e-3)
        cand = t_min * np.geomspace(1.0, 64.0, 97)
        viol = violation(cand / n_int)
        ok = np.nonzero(viol <= 1.0)[0]
        if ok.size:
            i = int(ok[0])
            if i > 0:  # refine between the last infeasible and the first feasible duration
                fine = np.linspace(cand[i - 1], cand[i], 9)
                vf = violation(fine / n_int)
                cand_t = fine[int(np.nonzero(vf <= 1.0)[0][0])]
            else:
                cand_t = cand[0]
            feasible = True
        else:
            cand_t = cand[int(np.argmin(viol))]
            feasible = False
        h_best = float(cand_t) / n_int
    ctrl = x + h_best * y
    spline = BSpline(knots, ctrl, DEGREE)
    total = h_best * n_int
    return LocalTrajectory(
        spline=spline,
        duration=float(total),
        via_times=np.arange(1, k + 1, dtype=float) * h_best,
        feasible=feasible,
        max_speed=max_speed,
        max_accel=max_accel,
    )
