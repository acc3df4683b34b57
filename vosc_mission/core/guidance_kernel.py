"""Compiled steps of the trajectory tracking in core.guidance (numba, cached on disk): the
nearest point on the sampled trajectory (over a time window, or following the route ahead
of the progress), the tracking reference and the rate limiter.

Same formulas as the Python definitions they replaced (the nearest-point search,
Tracker.reference, RateLimiter), summed in numpy's einsum order where those summed with
einsum, so the nearest-point search gives the same bits; norms are plain sums here (numpy's
BLAS dot can round the last bit differently). ENU, m, s, m/s.
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.kernel_jit import kernel as _jit

INSIDE = 1.0 - 1e-12  # plain |v|^2 below this share of limit^2: |v| < limit for sure


@_jit
def _dot3(ax, ay, az, bx, by, bz) -> float:
    return (ax * bx + az * bz) + ay * by  # the order of np.einsum("ij,ij->i") on 3 columns


@_jit
def nearest_k(pos, ab, den, times, lo, hi, qx, qy, qz) -> float:
    """Time (s) in [lo, hi] of the point nearest to q on the polyline through the samples
    pos (N, 3) m at times (N,) s; ab = pos[1:] - pos[:-1], den = max(|ab|^2, 1e-18)."""
    n = times.shape[0]
    i0 = max(int(np.searchsorted(times, lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(times, hi, side="left")), n - 1)
    if i1 <= i0:
        return min(max(lo, times[0]), times[n - 1])
    best, f_best, j_best = np.inf, 0.0, i0
    for j in range(i0, i1):
        f = _dot3(qx - pos[j, 0], qy - pos[j, 1], qz - pos[j, 2],
                  ab[j, 0], ab[j, 1], ab[j, 2]) / den[j]
        f = min(max(f, 0.0), 1.0)
        fx = pos[j, 0] + f * ab[j, 0] - qx
        fy = pos[j, 1] + f * ab[j, 1] - qy
        fz = pos[j, 2] + f * ab[j, 2] - qz
        dist = _dot3(fx, fy, fz, fx, fy, fz)
        if dist < best:  # the first of equal minima, as argmin
            best, f_best, j_best = dist, f, j
    t = times[j_best] + f_best * (times[j_best + 1] - times[j_best])
    return min(max(t, lo), hi)


@_jit
def _foot(pos, ab, den, j, f_min, qx, qy, qz):
    """(f, distance m) of the point of segment j nearest to q, f clamped to [f_min, 1]."""
    f = _dot3(qx - pos[j, 0], qy - pos[j, 1], qz - pos[j, 2],
              ab[j, 0], ab[j, 1], ab[j, 2]) / den[j]
    f = min(max(f, f_min), 1.0)
    fx = pos[j, 0] + f * ab[j, 0] - qx
    fy = pos[j, 1] + f * ab[j, 1] - qy
    fz = pos[j, 2] + f * ab[j, 2] - qz
    return f, math.sqrt(_dot3(fx, fy, fz, fx, fy, fz))


@_jit
def follow_k(pos, ab, den, times, arc, lo, reach, rise, anchored, qx, qy, qz) -> float:
    """Time (s) >= lo of the point nearest to q on the polyline ahead of lo, searched so
    that progress stays on its leg where the route comes back (loops, out-and-back,
    hairpins): only the stretch from lo to arc length arc(lo) + reach (m) is searched, and
    the search stops at the first minimum nearer than the point at lo once the distance
    grows again by more than `rise` (m). While the distance only grows from lo (the
    vehicle is behind lo, e.g. just past a cusp where the route turns back on itself) the
    search runs on to the end of the stretch, unless `anchored` (a minimum at lo counts
    too: locating the vehicle on the route the first time). pos (N, 3) m, times (N,) s,
    arc (N,) m."""
    n = times.shape[0]
    if n < 2:
        return times[0]
    i0 = min(max(int(np.searchsorted(times, lo, side="right")) - 1, 0), n - 2)
    span = times[i0 + 1] - times[i0]
    f0 = min(max((lo - times[i0]) / span, 0.0), 1.0) if span > 0.0 else 0.0
    s_end = arc[i0] + f0 * (arc[i0 + 1] - arc[i0]) + reach
    f_best, best = _foot(pos, ab, den, i0, f0, qx, qy, qz)
    fx = pos[i0, 0] + f0 * ab[i0, 0] - qx
    fy = pos[i0, 1] + f0 * ab[i0, 1] - qy
    fz = pos[i0, 2] + f0 * ab[i0, 2] - qz
    d_lo = math.sqrt(_dot3(fx, fy, fz, fx, fy, fz))
    j_best = i0
    stop = best + rise if (anchored or best < d_lo) else np.inf
    for j in range(i0 + 1, n - 1):
        if arc[j] > s_end:
            break
        f, d = _foot(pos, ab, den, j, 0.0, qx, qy, qz)
        if d < best:
            best, f_best, j_best = d, f, j
            if anchored or best < d_lo:
                stop = best + rise
        elif d > stop:
            break
    t = times[j_best] + f_best * (times[j_best + 1] - times[j_best])
    return min(max(t, lo), times[n - 1])


@_jit
def clip3_k(x, y, z, limit):
    """(x, y, z) scaled down to norm <= limit; zeros when not finite (guidance.clip_norm
    of the vector). The norm is only taken when the plain sum of squares does not
    settle the test."""
    if limit > 1e-100 and x * x + y * y + z * z < limit * limit * INSIDE:
        return x, y, z
    n = math.sqrt(x * x + y * y + z * z)
    if not math.isfinite(n):
        return 0.0, 0.0, 0.0
    if n > limit:
        k = limit / n
        return x * k, y * k, z * k
    return x, y, z


@_jit
def _at(arr, duration, dt, t):
    """Row t (s) of the samples arr (N, 3), linear between samples (Tracker._at)."""
    if duration <= 0.0:
        return arr[0, 0], arr[0, 1], arr[0, 2]
    x = min(max(t, 0.0), duration) / dt
    i = min(int(x), arr.shape[0] - 2)
    f = x - i
    return (arr[i, 0] + f * (arr[i + 1, 0] - arr[i, 0]),
            arr[i, 1] + f * (arr[i + 1, 1] - arr[i, 1]),
            arr[i, 2] + f * (arr[i + 1, 2] - arr[i, 2]))


@_jit
def reference_k(pos, vel, ab, den, times, arc, duration, dt, progress, window, reach, rise,
                lead, gain, max_correction, cruise, constant_speed, q):
    """(progress s, desired velocity (3,) m/s, nearest point (3,) m) of Tracker.reference
    for the vehicle at q (3,) m. Progress: follow_k within `reach` m when reach >= 0, else
    the nearest point within `window` s (nearest_k)."""
    qx, qy, qz = q[0], q[1], q[2]
    if duration > 0.0:
        if reach >= 0.0:
            near_t = follow_k(pos, ab, den, times, arc, progress, reach, rise, False,
                              qx, qy, qz)
        else:
            near_t = nearest_k(pos, ab, den, times, progress, min(progress + window, duration),
                               qx, qy, qz)
        progress = max(progress, near_t)
    n0, n1, n2 = _at(pos, duration, dt, progress)
    f0, f1, f2 = _at(vel, duration, dt, progress + lead)
    c0, c1, c2 = clip3_k(gain * (n0 - qx), gain * (n1 - qy), gain * (n2 - qz),
                         max_correction)
    if constant_speed:
        n = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        if n > 1e-6:
            s = cruise / n
            f0, f1, f2 = f0 * s, f1 * s, f2 * s
    out = np.empty(3)
    out[0], out[1], out[2] = clip3_k(f0 + c0, f1 + c1, f2 + c2, cruise)
    near = np.empty(3)
    near[0], near[1], near[2] = n0, n1, n2
    return progress, out, near


@_jit
def rate_limit_k(ref, target, max_speed, max_step):
    """ref + the change towards target (both (3,) m/s, clipped to max_speed), the change
    clipped to max_step (m/s): RateLimiter's output."""
    r0, r1, r2 = clip3_k(ref[0], ref[1], ref[2], max_speed)
    g0, g1, g2 = clip3_k(target[0], target[1], target[2], max_speed)
    e0, e1, e2 = clip3_k(g0 - r0, g1 - r1, g2 - r2, max_step)
    out = np.empty(3)
    out[0], out[1], out[2] = r0 + e0, r1 + e1, r2 + e2
    return out
