"""Trajectory tracking shared by the VOSC planner and the plain B-spline follower.

Progress-based: the reference is the trajectory point nearest to the vehicle (searched
only ahead of the previous one, so progress never goes back; with `reach` set, only as far
ahead as the vehicle can have flown, so progress stays on its leg where a route comes back
on itself), not the point "now" on a clock, so delays or detours never make the vehicle chase a running schedule. Desired
velocity = feed-forward trajectory velocity a short lead ahead + a bounded position
correction toward the nearest point, capped by the cruise speed and by the speed from
which the vehicle can still stop at the goal. The last stretch (and any return to the goal
after being pushed off it) is a direct final approach, `approach_velocity`: the
feed-forward of a trajectory that ends at rest is zero within `lead` of its end, so pure
tracking would stall there (about 0.5 a lead^2 = 0.2-0.4 m short). ENU, m, s, m/s.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.guidance_kernel import follow_k, nearest_k, rate_limit_k, reference_k

_F8 = np.dtype(float)


def as_f64(x, shape: tuple[int, ...]) -> np.ndarray:
    """x as a C-contiguous float64 array of `shape` (no copy when it already is one): what
    the compiled kernels take (another layout or dtype would compile a new signature)."""
    if (type(x) is np.ndarray and x.dtype is _F8 and x.shape == shape
            and x.flags.c_contiguous):
        return x
    return np.ascontiguousarray(np.asarray(x, dtype=float).reshape(shape))


def _vec3(x) -> np.ndarray:
    return as_f64(x, (3,))


def norm3(v: np.ndarray) -> float:
    """Norm of a (3,) float64 array (its unit): bit for bit np.linalg.norm, which computes
    sqrt(v.dot(v)) of the contiguous vector too (the same BLAS dot), without its Python
    overhead."""
    return math.sqrt(v.dot(v)) if v.flags.c_contiguous else float(np.linalg.norm(v))


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """`v` scaled down to norm <= limit; zeros for non-finite input."""
    if type(v) is np.ndarray and v.ndim == 1 and v.dtype is _F8 and v.flags.c_contiguous:
        n = math.sqrt(v.dot(v))
    else:
        n = float(np.linalg.norm(v))
    if not math.isfinite(n):
        return np.zeros(3)
    return v * (limit / n) if n > limit else v


def approach_velocity(goal: np.ndarray, position: np.ndarray, speed: float,
                      max_accel: float, gain: float) -> np.ndarray:
    """Velocity (m/s) straight at `goal` (m): |v| = min(speed, gain d, sqrt(max_accel d)).

    d = distance to the goal (m). sqrt(a d) is the speed from which half of max_accel
    (m/s^2) stops the vehicle on the goal (same as `Tracker.stop_cap`); gain (1/s, core.tuning.ApproachTuning.gain) d makes the
    last centimetres an exponential settle (time constant 1/gain s) instead of a stall.
    """
    e = np.asarray(goal, float) - np.asarray(position, float)
    d = float(np.linalg.norm(e))
    if not math.isfinite(d) or d < 1e-9:
        return np.zeros(3)
    s = min(float(speed), gain * d, math.sqrt(max(max_accel, 0.0) * d))
    return e * (s / d)


def sensing_speed_limit(sensing_range: float, radius: float, max_accel: float,
                        latency: float) -> float:
    """Highest speed (m/s) from which the vehicle still stops before an obstacle first seen
    at the edge of the sensing range.

    An obstacle of (inflated) radius `radius` (m) whose centre enters the range
    `sensing_range` (m) leaves d_free = sensing_range - radius of free way; the stop takes
    v latency (reaction, s) + v^2 / (2 max_accel) (braking, m/s^2). Returns the v that
    makes the two equal, v = sqrt((a L)^2 + 2 a d_free) - a L, and 0 when d_free <= 0.
    """
    d_free = float(sensing_range) - float(radius)
    if not d_free > 0.0 or not max_accel > 0.0:
        return 0.0
    al = float(max_accel) * max(float(latency), 0.0)
    return math.sqrt(al * al + 2.0 * float(max_accel) * d_free) - al


class Tracker:
    """Progress-based tracking of one trajectory (global or local).

    traj: anything with .duration (s) and array-valued .position(t), .velocity(t). The
    trajectory is sampled once every `sample_dt` s (at most MAX_SAMPLES points); per step
    the nearest point is searched on that polyline (compiled, core.guidance_kernel: ~1 us)
    and the state interpolated linearly (sub-millimetre error at 20 ms, instead of several
    spline evaluations).
    gain: position correction (1/s); lead (s): feed-forward read this far ahead of the
    nearest point (also starts the vehicle from rest); window (s): how far ahead the
    nearest point is searched per call; max_correction (m/s): cap on the correction;
    constant_speed: follow the path geometry at the cruise speed instead of the
    trajectory's own timing (used for local replanning splines).
    reach (m) and speed_bound (m/s): when reach is given, progress follows the route
    instead (`follow`): per call it looks ahead at most reach + speed_bound x the time since
    the previous call (what the vehicle can have flown) along the path and stops at the first
    minimum of the distance (FOLLOW_RISE), so it never jumps to another leg of a route that
    comes back (out-and-back, loops, figure eights, hairpins). The first call (no previous
    time) locates the vehicle: the first minimum along the whole route.
    """

    MAX_SAMPLES = 200_000
    FOLLOW_RISE = 0.2  # m, the distance growing this much past a minimum ends the search

    def __init__(self, traj, cruise: float, max_accel: float, gain: float = 1.2,
                 lead: float = 0.3, window: float = 2.0, max_correction: float | None = None,
                 progress: float = 0.0, constant_speed: bool = False,
                 sample_dt: float = 0.02, reach: float | None = None,
                 speed_bound: float | None = None) -> None:
        self.traj = traj
        self.duration = float(traj.duration)
        self.cruise = float(cruise)
        self.max_accel = float(max_accel)
        self.gain = float(gain)  # floats and a bool: the kernels' argument types
        self.lead = float(lead)
        self.window = float(window)
        self.max_correction = float(max(1.0, 0.6 * cruise) if max_correction is None
                                    else max_correction)
        self.progress = float(min(max(progress, 0.0), self.duration))
        self.constant_speed = bool(constant_speed)
        n = int(min(max(math.ceil(self.duration / sample_dt), 1), self.MAX_SAMPLES))
        self.times = np.linspace(0.0, self.duration, n + 1)
        self.pos = np.ascontiguousarray(np.asarray(traj.position(self.times), float)
                                        .reshape(-1, 3))
        self.vel = np.ascontiguousarray(np.asarray(traj.velocity(self.times), float)
                                        .reshape(-1, 3))
        self.end = self.pos[-1].copy()
        self.sample_step = self.duration / n if n else 1.0
        # per-trajectory constants of the nearest-point search: segments and their |ab|^2
        self._ab = self.pos[1:] - self.pos[:-1]
        self._den = np.maximum(np.einsum("ij,ij->i", self._ab, self._ab), 1e-18)
        # arc length (m) of the polyline at each sample
        self.arc = np.concatenate(([0.0], np.cumsum(np.sqrt(
            np.einsum("ij,ij->i", self._ab, self._ab)))))
        self.reach = -1.0 if reach is None else float(reach)  # < 0: the time window instead
        self.speed_bound = float(cruise if speed_bound is None else speed_bound)
        self._t_prev: float | None = None

    @property
    def finished(self) -> bool:
        """Progress reached the end of the trajectory."""
        return self.progress >= self.duration - 1e-9

    def nearest(self, position: np.ndarray, t: float | None = None) -> float:
        """Time (s) of the sampled point nearest to `position`, within the search window
        (ahead of the progress along the route within `_reach(t)` m when `reach` is set;
        t: the caller's clock, s)."""
        lo = self.progress
        if self.reach >= 0.0:
            if self._t_prev is None and t is not None and math.isfinite(t):
                self._t_prev = float(t)  # the first call: where along the route is it?
                return self.follow(position, lo, math.inf, anchored=True)
            return self.follow(position, lo, self._reach(t))
        return self.nearest_between(position, lo, min(lo + self.window, self.duration))

    def _reach(self, t: float | None) -> float:
        """Look-ahead (m) for a call at time t (s): reach + speed_bound x the time since the
        previous call (>= 0); remembers t."""
        if t is None or not math.isfinite(t):
            return self.reach
        dt = 0.0 if self._t_prev is None else max(t - self._t_prev, 0.0)
        if self._t_prev is None or t > self._t_prev:
            self._t_prev = float(t)
        return self.reach + self.speed_bound * dt

    def follow(self, position: np.ndarray, lo: float, reach: float,
               rise: float | None = None, anchored: bool = False) -> float:
        """Time (s) >= lo of the point nearest to `position` on the route ahead of lo:
        within `reach` m along the path, the first minimum (the distance growing by `rise`
        m past it ends the search; FOLLOW_RISE by default; anchored: a minimum at lo
        counts too). Compiled: guidance_kernel.follow_k.
        """
        q = _vec3(position)
        if self.duration <= 0.0:
            return 0.0
        return follow_k(self.pos, self._ab, self._den, self.times, self.arc, float(lo),
                        float(reach), self.FOLLOW_RISE if rise is None else float(rise),
                        bool(anchored), q[0], q[1], q[2])

    def arc_at(self, t: float) -> float:
        """Arc length (m) along the sampled path at time t (s)."""
        if self.duration <= 0.0:
            return 0.0
        x = min(max(t, 0.0), self.duration) / self.sample_step
        i = min(int(x), len(self.times) - 2)
        return float(self.arc[i] + (x - i) * (self.arc[i + 1] - self.arc[i]))

    def nearest_between(self, position: np.ndarray, lo: float, hi: float) -> float:
        """Time (s) in [lo, hi] of the point nearest to `position` on the polyline through
        the samples (compiled: guidance_kernel.nearest_k)."""
        q = _vec3(position)
        return nearest_k(self.pos, self._ab, self._den, self.times, float(lo), float(hi),
                         q[0], q[1], q[2])

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) at time t (s), linear between samples."""
        if self.duration <= 0.0:
            return self.pos[0], self.vel[0]
        x = min(max(t, 0.0), self.duration) / self.sample_step
        i = min(int(x), len(self.times) - 2)
        f = x - i
        return (self.pos[i] + f * (self.pos[i + 1] - self.pos[i]),
                self.vel[i] + f * (self.vel[i + 1] - self.vel[i]))

    def sample_at(self, arr: np.ndarray, t: float) -> list[float]:
        """Row t (s) of the samples `arr` (pos or vel) as floats, linear between samples:
        the same numbers as `state`."""
        if self.duration <= 0.0:
            return arr[0].tolist()
        x = min(max(t, 0.0), self.duration) / self.sample_step
        i = min(int(x), len(self.times) - 2)
        f = x - i
        (a0, a1, a2), (b0, b1, b2) = arr[i : i + 2].tolist()
        return [a0 + f * (b0 - a0), a1 + f * (b1 - a1), a2 + f * (b2 - a2)]

    def reference(self, position: np.ndarray,
                  t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(desired velocity (3,) m/s, nearest trajectory point (3,) m); advances progress
        (t: the caller's clock, s, for the look-ahead when `reach` is set).

        Feed-forward velocity `lead` s past the nearest point (at the cruise speed when
        constant_speed) plus gain x the offset to it, capped at max_correction, all
        capped at the cruise speed (compiled: guidance_kernel.reference_k)."""
        reach = self._reach(t) if self.reach >= 0.0 else -1.0
        self.progress, v, near = reference_k(
            self.pos, self.vel, self._ab, self._den, self.times, self.arc, self.duration,
            self.sample_step, self.progress, self.window, reach, self.FOLLOW_RISE, self.lead,
            self.gain, self.max_correction, self.cruise, self.constant_speed,
            _vec3(position))
        return v, near

    def stop_cap(self, v: np.ndarray, goal: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Cap |v| so that half of max_accel stops the vehicle at `goal` (m)."""
        dist = norm3(np.asarray(goal, float) - np.asarray(position, float))
        return clip_norm(v, math.sqrt(self.max_accel * dist) + 1e-9)


class RateLimiter:
    """Velocity commands within max speed (m/s) and max_accel * (t - t_prev) (m/s^2 * s).

    Reference is the previous command, or the measured velocity on the first call; dt is
    clamped to [0, max_dt] (a repeated or earlier time allows no change; the first call
    uses first_dt).
    """

    def __init__(self, max_speed: float, max_accel: float, first_dt: float = 0.02,
                 max_dt: float = 0.25) -> None:
        self.max_speed = float(max_speed)
        self.max_accel = float(max_accel)
        self.first_dt = first_dt
        self.max_dt = max_dt
        self.t_prev: float | None = None
        self.v_prev: np.ndarray | None = None

    def __call__(self, t: float, target: np.ndarray, measured: np.ndarray) -> np.ndarray:
        if self.t_prev is None or self.v_prev is None:
            ref = np.asarray(measured, float)
            ref = ref if np.all(np.isfinite(ref)) else np.zeros(3)
            dt = self.first_dt
        else:
            ref = self.v_prev
            dt = min(max(t - self.t_prev, 0.0), self.max_dt) if math.isfinite(t) else 0.0
        # ref and target within max_speed, the change clipped to max_accel dt (compiled)
        out = rate_limit_k(_vec3(ref), _vec3(target), self.max_speed, self.max_accel * dt)
        if math.isfinite(t) and (self.t_prev is None or t >= self.t_prev):
            self.t_prev = float(t)
        self.v_prev = out
        return out.copy()
