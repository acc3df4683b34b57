"""`GlobalTrajectory.through_waypoints`: a clamped cubic B-spline interpolating the route
(every waypoint, not only start and goal), time-parametrised by a speed profile along arc
length so |v| <= max_speed and |a| <= max_accel; starts and ends at rest. ENU, m, s."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from vosc_mission.core import timing
from vosc_mission.core.bspline_basis import BSpline, assign_sites, curvature, interpolating_spline
from vosc_mission.core.bspline_sampling import sample_grid

_DUP_TOL = 1e-6  # m, consecutive waypoints closer than this are one waypoint
_ACCEL_SAFETY = 0.97  # the speed profile plans for this fraction of max_accel
_MAX_INTERVALS = 50_000  # spline intervals at most (crowded waypoints refine the knots)
_MERGE_FRACTION = 4e-5  # waypoints closer than this fraction of the route length merge
_VERIFY_ROUNDS = 8  # max re-profiling rounds when the between-sample check finds |a| too big


class Trajectory(Protocol):
    """Evaluation interface shared by the global and the local trajectories.

    t in seconds (scalar -> (3,), array (K,) -> (K, 3)); t outside [0, duration] clamps.
    """

    duration: float

    def position(self, t: np.ndarray | float) -> np.ndarray: ...

    def velocity(self, t: np.ndarray | float) -> np.ndarray: ...

    def acceleration(self, t: np.ndarray | float) -> np.ndarray: ...


def as_times(t: np.ndarray | float, duration: float) -> tuple[np.ndarray, bool]:
    scalar = np.ndim(t) == 0
    tt = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, duration)
    return tt, scalar


def scalar_or_array(x: np.ndarray, scalar: bool) -> np.ndarray:
    return x[0] if scalar else x


def _merge_close(r: np.ndarray, tol: float) -> np.ndarray:
    """Drop waypoints within tol (m) of the previously kept one; the goal stays exact."""
    kept = [r[0]]
    for q in r[1:]:
        if float(np.linalg.norm(q - kept[-1])) > tol:
            kept.append(q)
    out = np.array(kept)
    out[-1] = r[-1]
    return out


def _clean_route(route: np.ndarray) -> np.ndarray:
    """Validated (M', 3) route: near-duplicates merged (see _DUP_TOL, _MERGE_FRACTION)."""
    r = np.asarray(route, float)
    if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
        raise ValueError(f"route must have shape (M, 3) with M >= 1, got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("route contains non-finite coordinates")
    out = _merge_close(r, _DUP_TOL)
    total = float(np.sum(np.linalg.norm(np.diff(out, axis=0), axis=1)))
    tol = max(_DUP_TOL, _MERGE_FRACTION * total)
    if tol > _DUP_TOL:
        out = _merge_close(out, tol)
    return out


def check_limits(max_speed: float, max_accel: float) -> None:
    for name, val in (("max_speed", max_speed), ("max_accel", max_accel)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be finite and > 0, got {val}")


@dataclass
class GlobalTrajectory:
    """Time-parametrised cubic B-spline through a route (ENU, m, s).

    Built by `through_waypoints`; all arrays are over a dense sample grid (G,) along the
    spline parameter u: arc length `_s` (m), speed `_v` (m/s), time `_t` (s), positions
    `_p` (G, 3). Between samples the tangential acceleration is constant and u(s) is a
    cubic Hermite interpolant with du/ds = 1/|C'(u)|.
    """

    spline: BSpline | None
    route: np.ndarray  # (M', 3) waypoints after removing consecutive duplicates
    waypoint_u: np.ndarray  # (M',) spline parameter of each waypoint
    max_speed: float
    max_accel: float
    spacing: float
    _u: np.ndarray
    _s: np.ndarray
    _v: np.ndarray
    _t: np.ndarray
    _at: np.ndarray  # (G-1,) tangential acceleration per interval, m/s^2
    _p: np.ndarray
    _dsdu: np.ndarray  # (G,) |C'(u)| at samples
    _tan_int: np.ndarray  # (G-1, 3) unit chord direction per interval (fallback tangent)
    duration: float = 0.0
    arc_length: float = 0.0
    _d1: BSpline | None = field(default=None, repr=False)
    _d2: BSpline | None = field(default=None, repr=False)

    # -- construction ---------------------------------------------------------------------

    @classmethod
    def through_waypoints(
        cls,
        route: np.ndarray,
        max_speed: float,
        max_accel: float,
        spacing: float = 5.0,
        samples_per_interval: int | None = None,
    ) -> GlobalTrajectory:
        """Interpolating cubic B-spline through every waypoint, at rest at both ends.

        route: (M, 3) ENU m, M >= 1 (consecutive duplicates are merged; one distinct point
        gives a stationary trajectory of duration 0). spacing: control point spacing dl (m):
        leg i of length L_i gets n_i = ceil(L_i/dl) intervals, so the spline interpolates
        sum n_i + 1 points (= ceil(L/dl) + 1 for a straight route: the paper's N) and has
        sum n_i + 3 control points. Speed <= max_speed (m/s), |accel| <= max_accel (m/s^2).
        """
        check_limits(max_speed, max_accel)
        if not (math.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be finite and > 0, got {spacing}")
        pts = _clean_route(route)
        if pts.shape[0] == 1:
            return cls._stationary(pts, max_speed, max_accel, spacing)

        legs = np.diff(pts, axis=0)
        leg_len = np.linalg.norm(legs, axis=1)
        cum = np.concatenate(([0.0], np.cumsum(leg_len)))
        total = float(cum[-1])
        m = max(1, math.ceil(total / spacing - 1e-9))
        while True:  # refine only when waypoints crowd closer than the knot spacing
            h = total / m
            uw = cum / h
            uw[-1] = float(m)
            k = assign_sites(uw, m)
            if k is not None:
                break
            if m >= _MAX_INTERVALS:  # unreachable after _clean_route's merge; kept as a guard
                raise ValueError(f"route: waypoints too close together for spacing {spacing} m")
            m = min(2 * m, _MAX_INTERVALS)
        # sites: polyline points at the knots (arc length j h), waypoints at their arc length
        sites = np.arange(m + 1, dtype=float)
        sites[k] = uw
        q = np.stack([np.interp(sites * h, cum, pts[:, c]) for c in range(3)], axis=1)
        q[k] = pts
        dir0 = legs[0] / leg_len[0]
        dir1 = legs[-1] / leg_len[-1]
        spline = interpolating_spline(q, dir0 * h, dir1 * h, sites)
        waypoint_u = uw

        if samples_per_interval is None:
            samples_per_interval = int(np.clip(math.ceil(h / 0.2), 16, 64))
        g = max(4, min(samples_per_interval, max(4, 200_000 // m)))
        return cls._from_spline(spline, pts, waypoint_u, max_speed, max_accel, spacing, g)

    @classmethod
    def _stationary(
        cls, pts: np.ndarray, max_speed: float, max_accel: float, spacing: float
    ) -> GlobalTrajectory:
        p = pts[:1].copy()
        return cls(
            spline=None, route=pts, waypoint_u=np.zeros(1), max_speed=max_speed,
            max_accel=max_accel, spacing=spacing, _u=np.zeros(1), _s=np.zeros(1),
            _v=np.zeros(1), _t=np.zeros(1), _at=np.zeros(0), _p=p, _dsdu=np.zeros(1),
            _tan_int=np.zeros((0, 3)), duration=0.0, arc_length=0.0,
        )  # fmt: skip

    @classmethod
    def _from_spline(
        cls,
        spline: BSpline,
        pts: np.ndarray,
        waypoint_u: np.ndarray,
        max_speed: float,
        max_accel: float,
        spacing: float,
        g: int,
    ) -> GlobalTrajectory:
        d1s, d2s = spline.derivative(), spline.derivative(2)
        u, cusp_idx = sample_grid(spline, d1s, d2s, g, max_speed, max_accel, waypoint_u)
        p = spline(u)
        d1, d2 = d1s(u), d2s(u)
        speed_u = np.linalg.norm(d1, axis=1)
        # arc length: 2-point Gauss-Legendre on every sub-interval
        du = np.diff(u)
        mid = 0.5 * (u[:-1] + u[1:])
        off = du / (2.0 * math.sqrt(3.0))
        ga = np.linalg.norm(d1s(mid - off), axis=1)
        gb = np.linalg.norm(d1s(mid + off), axis=1)
        ds = 0.5 * du * (ga + gb)
        s = np.concatenate(([0.0], np.cumsum(ds)))

        chord = np.diff(p, axis=0)
        chord_len = np.linalg.norm(chord, axis=1)
        tan_int = np.where(
            chord_len[:, None] > 0, chord / np.maximum(chord_len, 1e-300)[:, None], 0.0
        )
        # A cusp (C' vanishes, relative to the typical |C'|: the route reverses there) must be
        # passed at rest; leaving a cusp from rest keeps kappa v^2 bounded, so its own
        # (infinite) curvature is not spread to the neighbouring samples.
        cusp = np.zeros(u.size, dtype=bool)
        cusp[cusp_idx] = True
        # Curvature bound per sample: analytic curvature at samples and interval midpoints,
        # and the discrete turning rate (angle between successive chords / arc length);
        # then the max over each sample's neighbourhood.
        k_samp = np.where(cusp, 0.0, curvature(d1, d2))
        k_mid = curvature(d1s(mid), d2s(mid))
        k_int = np.maximum(k_mid, np.maximum(k_samp[:-1], k_samp[1:]))
        if tan_int.shape[0] > 1:
            cosang = np.clip(np.sum(tan_int[:-1] * tan_int[1:], axis=1), -1.0, 1.0)
            turn = np.arccos(cosang) / np.maximum(0.5 * (ds[:-1] + ds[1:]), 1e-300)
            turn = np.where(cusp[1:-1], 0.0, turn)
            turn_int = np.zeros_like(k_int)
            turn_int[:-1] = np.maximum(turn_int[:-1], turn)
            turn_int[1:] = np.maximum(turn_int[1:], turn)
            k_int = np.maximum(k_int, turn_int)
        kappa = np.zeros(u.size)
        kappa[:-1] = k_int
        kappa[1:] = np.maximum(kappa[1:], k_int)

        a_plan = _ACCEL_SAFETY * max_accel
        cap = timing.curvature_speed_cap(kappa, max_speed, a_plan)
        cap[cusp] = 0.0
        fractions = np.linspace(0.0, 1.0, 9)
        for _ in range(_VERIFY_ROUNDS):
            v = timing.speed_profile(ds, kappa, cap, a_plan)
            t, at = timing.times_from_profile(ds, v)
            traj = cls(
                spline=spline, route=pts, waypoint_u=waypoint_u, max_speed=max_speed,
                max_accel=max_accel, spacing=spacing, _u=u, _s=s, _v=v, _t=t, _at=at, _p=p,
                _dsdu=speed_u, _tan_int=tan_int, duration=float(t[-1]),
                arc_length=float(s[-1]), _d1=d1s, _d2=d2s,
            )  # fmt: skip
            # safety net: check |a| between samples, slow down where the bound was missed
            tc = (t[:-1, None] + fractions[None] * np.diff(t)[:, None]).ravel()
            acc = np.linalg.norm(traj.acceleration(tc), axis=1).reshape(-1, fractions.size)
            worst = acc.max(axis=1)
            bad = worst > max_accel * (1.0 - 1e-6)
            if not np.any(bad):
                break
            factor = np.sqrt(a_plan / worst[bad]) * 0.9
            ib = np.nonzero(bad)[0]
            cap[ib] = np.minimum(cap[ib], v[ib] * factor)
            cap[ib + 1] = np.minimum(cap[ib + 1], v[ib + 1] * factor)
        return traj

    def __post_init__(self) -> None:
        # plain-float copies of the sample grid for the scalar fast paths
        self._lt = self._t.tolist()
        self._ls = self._s.tolist()
        self._lv = self._v.tolist()
        self._la = self._at.tolist()
        self._lu = self._u.tolist()
        self._ld = self._dsdu.tolist()

    def _state1(self, t: float) -> tuple[float, float, float, int]:
        """Scalar `_state`: (u, speed, tangential accel, interval) at time t (clamped)."""
        tl = self._lt
        t = 0.0 if t < 0.0 else (self.duration if t > self.duration else t)
        i = bisect.bisect_right(tl, t) - 1
        i = 0 if i < 0 else (len(tl) - 2 if i > len(tl) - 2 else i)
        tau = t - tl[i]
        a, v0 = self._la[i], self._lv[i]
        s0, s1 = self._ls[i], self._ls[i + 1]
        sv = min(max(s0 + v0 * tau + 0.5 * a * tau * tau, s0), s1)
        v = max(v0 + a * tau, 0.0)
        h = s1 - s0
        u0, u1 = self._lu[i], self._lu[i + 1]
        if h <= 0.0:
            return u0, v, a, i
        sec = (u1 - u0) / h
        d0, d1 = self._ld[i], self._ld[i + 1]
        m0 = min(1.0 / d0, 3.0 * sec) if d0 > 0 else 3.0 * sec
        m1 = min(1.0 / d1, 3.0 * sec) if d1 > 0 else 3.0 * sec
        x = (sv - s0) / h
        x2 = x * x
        x3 = x2 * x
        u = ((2 * x3 - 3 * x2 + 1) * u0 + (x3 - 2 * x2 + x) * h * m0
             + (-2 * x3 + 3 * x2) * u1 + (x3 - x2) * h * m1)  # fmt: skip
        return u, v, a, i

    def _kin1(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """Scalar (position, velocity, acceleration) as plain lists."""
        u, v, a, i = self._state1(t)
        p = self.spline.point(u)  # type: ignore[union-attr]
        d1 = self._d1.point(u)  # type: ignore[union-attr]
        d2 = self._d2.point(u)  # type: ignore[union-attr]
        sp_u = math.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2])
        if sp_u > 1e-12:
            tan = [c / sp_u for c in d1]
            dot = d2[0] * tan[0] + d2[1] * tan[1] + d2[2] * tan[2]
            kv = [(d2[c] - dot * tan[c]) / (sp_u * sp_u) for c in range(3)]
        else:
            tan = self._tan_int[i].tolist()
            kv = [0.0, 0.0, 0.0]
        vel = [c * v for c in tan]
        acc = [tan[c] * a + kv[c] * v * v for c in range(3)]
        return p, vel, acc

    # -- evaluation -------------------------------------------------------------------------

    @property
    def goal(self) -> np.ndarray:
        """Last waypoint (3,), m."""
        return self.route[-1].copy()

    @property
    def start(self) -> np.ndarray:
        """First waypoint (3,), m."""
        return self.route[0].copy()

    @property
    def waypoint_times(self) -> np.ndarray:
        """Time (s) at which the trajectory passes each (de-duplicated) waypoint."""
        return self._time_at_u(self.waypoint_u)

    def _time_at_u(self, uq: np.ndarray) -> np.ndarray:
        if self.spline is None:
            return np.zeros(np.size(uq))
        return np.interp(uq, self._u, self._t)

    def _state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(u, speed, tangential accel, interval index) at clamped times t (K,)."""
        tg = self._t
        i = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, tg.size - 2)
        tau = t - tg[i]
        a = self._at[i]
        v0 = self._v[i]
        s0, s1 = self._s[i], self._s[i + 1]
        sv = np.clip(s0 + v0 * tau + 0.5 * a * tau * tau, s0, s1)
        v = np.clip(v0 + a * tau, 0.0, None)
        # u(s): cubic Hermite on [s0, s1] with slopes du/ds = 1/|C'| (capped for monotonicity)
        h = s1 - s0
        u0, u1 = self._u[i], self._u[i + 1]
        sec = np.where(h > 0, (u1 - u0) / np.where(h > 0, h, 1.0), 0.0)
        with np.errstate(divide="ignore"):
            m0 = np.minimum(1.0 / self._dsdu[i], 3.0 * sec)
            m1 = np.minimum(1.0 / self._dsdu[i + 1], 3.0 * sec)
        x = np.where(h > 0, (sv - s0) / np.where(h > 0, h, 1.0), 0.0)
        x2, x3 = x * x, x * x * x
        u = (
            (2 * x3 - 3 * x2 + 1) * u0
            + (x3 - 2 * x2 + x) * h * m0
            + (-2 * x3 + 3 * x2) * u1
            + (x3 - x2) * h * m1
        )
        return u, v, a, i

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """Position (m) at time t (s): (3,) for scalar t, (K, 3) for t of shape (K,)."""
        if np.ndim(t) == 0 and self.spline is not None:
            return np.array(self.spline.point(self._state1(float(t))[0]))
        tt, scalar = as_times(t, self.duration)
        if self.spline is None:
            return scalar_or_array(np.repeat(self._p, tt.size, axis=0), scalar)
        u, _, _, _ = self._state(tt)
        return scalar_or_array(self.spline(u), scalar)

    def _frames(self, tt: np.ndarray):
        u, v, a, i = self._state(tt)
        d1 = self._d1(u)
        d2 = self._d2(u)
        sp_u = np.linalg.norm(d1, axis=1)
        ok = sp_u > 1e-12
        tan = np.where(ok[:, None], d1 / np.where(ok, sp_u, 1.0)[:, None], self._tan_int[i])
        normal_part = d2 - np.sum(d2 * tan, axis=1)[:, None] * tan
        k_vec = np.where(ok[:, None], normal_part / np.where(ok, sp_u, 1.0)[:, None] ** 2, 0.0)
        return v, a, tan, k_vec

    def velocity(self, t: np.ndarray | float) -> np.ndarray:
        """Velocity (m/s) at time t (s); zero at t <= 0 and t >= duration."""
        if np.ndim(t) == 0 and self.spline is not None:
            return np.array(self._kin1(float(t))[1])
        tt, scalar = as_times(t, self.duration)
        if self.spline is None:
            return scalar_or_array(np.zeros((tt.size, 3)), scalar)
        v, _, tan, _ = self._frames(tt)
        return scalar_or_array(tan * v[:, None], scalar)

    def acceleration(self, t: np.ndarray | float) -> np.ndarray:
        """Acceleration (m/s^2): tangential dv/dt plus normal kappa v^2 (d^2C/ds^2 v^2)."""
        if np.ndim(t) == 0 and self.spline is not None:
            return np.array(self._kin1(float(t))[2])
        tt, scalar = as_times(t, self.duration)
        if self.spline is None:
            return scalar_or_array(np.zeros((tt.size, 3)), scalar)
        v, a, tan, k_vec = self._frames(tt)
        return scalar_or_array(tan * a[:, None] + k_vec * (v * v)[:, None], scalar)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position m, velocity m/s, acceleration m/s^2), each (3,), at one time t (s)."""
        if self.spline is None:
            return self._p[0].copy(), np.zeros(3), np.zeros(3)
        p, v, a = self._kin1(float(t))
        return np.array(p), np.array(v), np.array(a)

    def curvature(self, t: np.ndarray | float) -> np.ndarray:
        """Geometric curvature (1/m) of the path at time t: () for scalar t, (K,) else."""
        tt, scalar = as_times(t, self.duration)
        if self.spline is None:
            return scalar_or_array(np.zeros(tt.size), scalar)
        u, _, _, _ = self._state(tt)
        k = curvature(self._d1(u), self._d2(u))
        return k[0] if scalar else k
