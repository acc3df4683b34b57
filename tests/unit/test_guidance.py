"""Route tracking helpers: the fast paths (float 3-vectors, cached nearest-point search,
norms without np.linalg.norm) give bit for bit the numbers of their plain numpy
definitions, written out here, and the nearest point is the nearest one."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core.guidance import (
    RateLimiter,
    Tracker,
    clip_norm,
    norm3,
)
from vosc_mission.core.guidance_kernel import clip3_k

# -- plain definitions (the code before the fast paths) ---------------------------------

def clip_norm_def(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not math.isfinite(n):
        return np.zeros(3)
    return v * (limit / n) if n > limit else v


def nearest_def(times, pts, q, lo, hi) -> float:
    i0 = max(int(np.searchsorted(times, lo, side="right")) - 1, 0)
    i1 = min(int(np.searchsorted(times, hi, side="left")), len(times) - 1)
    if i1 <= i0:
        return float(min(max(lo, times[0]), times[-1]))
    a, b = pts[i0:i1], pts[i0 + 1 : i1 + 1]
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    f = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(den, 1e-18), 0.0, 1.0)
    foot = a + f[:, None] * ab
    dist = np.einsum("ij,ij->i", foot - q, foot - q)
    j = int(np.argmin(dist))
    t = times[i0 + j] + f[j] * (times[i0 + j + 1] - times[i0 + j])
    return float(min(max(t, lo), hi))


def reference_def(tr: Tracker, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tracker.reference as np.ndarray code (advances tr.progress like the method)."""
    if tr.duration > 0.0:
        tr.progress = max(tr.progress, nearest_def(tr.times, tr.pos, position, tr.progress,
                                                   min(tr.progress + tr.window, tr.duration)))
    near, _ = tr.state(tr.progress)
    _, ff = tr.state(tr.progress + tr.lead)
    corr = clip_norm_def(tr.gain * (near - position), tr.max_correction)
    if tr.constant_speed:
        n = float(np.linalg.norm(ff))
        ff = ff * (tr.cruise / n) if n > 1e-6 else ff
    return clip_norm_def(ff + corr, tr.cruise), near


class RateLimiterDef:
    def __init__(self, max_speed, max_accel, first_dt=0.02, max_dt=0.25):
        self.max_speed, self.max_accel, self.first_dt, self.max_dt = (
            max_speed, max_accel, first_dt, max_dt)
        self.t_prev = self.v_prev = None

    def __call__(self, t, target, measured):
        if self.t_prev is None or self.v_prev is None:
            ref = np.asarray(measured, float)
            ref = ref if np.all(np.isfinite(ref)) else np.zeros(3)
            dt = self.first_dt
        else:
            ref = self.v_prev
            dt = min(max(t - self.t_prev, 0.0), self.max_dt) if math.isfinite(t) else 0.0
        ref = clip_norm_def(ref, self.max_speed)
        target = clip_norm_def(np.asarray(target, float), self.max_speed)
        out = ref + clip_norm_def(target - ref, self.max_accel * dt)
        if math.isfinite(t) and (self.t_prev is None or t >= self.t_prev):
            self.t_prev = float(t)
        self.v_prev = out
        return out.copy()


class Wiggle:
    """A trajectory with a loop-back option: x = c t, y = a sin(w t), z = b t (1 - t / T)."""

    def __init__(self, duration, c, a, w, b):
        self.duration, self.c, self.a, self.w, self.b = duration, c, a, w, b

    def position(self, t):
        t = np.asarray(t, float)
        return np.stack([self.c * t, self.a * np.sin(self.w * t),
                         self.b * t * (1.0 - t / self.duration)], axis=-1)

    def velocity(self, t):
        t = np.asarray(t, float)
        return np.stack([np.full_like(t, self.c), self.a * self.w * np.cos(self.w * t),
                         self.b * (1.0 - 2.0 * t / self.duration)], axis=-1)


def same(a, b) -> bool:
    """Bit for bit (NaN == NaN, +0 vs -0 told apart)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


vectors = st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=3, max_size=3)


# -- tests -------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(vectors, st.integers(-12, 6))
def test_norms_are_np_linalg_norm_bit_for_bit(xyz, exp):
    v = np.array(xyz) * 10.0**exp
    assert norm3(v) == float(np.linalg.norm(v))
    strided = np.repeat(v, 2)[::2]  # not contiguous: falls back to np.linalg.norm
    assert norm3(strided) == float(np.linalg.norm(v))


@settings(max_examples=300, deadline=None)
@given(vectors, st.one_of(st.just(0.0), st.floats(1e-6, 1e3)), st.sampled_from([1.0, 1e-9, 1e9]))
def test_clip_norm_is_its_definition(xyz, limit, scale):
    v = np.array(xyz) * scale
    assert same(clip_norm(v, limit), clip_norm_def(v, limit))
    assert float(np.linalg.norm(clip_norm(v, limit))) <= limit * (1 + 1e-12) + 1e-300
    for bad in (np.inf, np.nan):
        assert same(clip_norm(np.array([bad, 0.0, 1.0]), limit), np.zeros(3))
        assert same(clip3_k(bad, 0.0, 1.0, limit), np.zeros(3))

    def close(got, want):  # the compiled one sums the squares plainly: a few ulps
        return np.all(np.abs(np.array(got) - want) <= 1e-15 * float(np.linalg.norm(v)))

    assert close(clip3_k(*v.tolist(), limit), clip_norm_def(v, limit))
    # on the limit and an ulp either side of it, where the shortcut must not decide
    n = float(np.linalg.norm(v))
    if n > 0.0:
        for lim in (n, np.nextafter(n, 0.0), np.nextafter(n, np.inf), n * (1 - 1e-12),
                    n * (1 + 1e-12), n * 1e-120, n * 1e-170):
            got = clip3_k(*v.tolist(), lim)
            assert close(got, clip_norm_def(v, lim))
            # |got| <= lim, measured scaled
            if lim > 1e-150:  # below, squares are subnormal: no norm is exact (numpy's either)
                assert float(np.linalg.norm(np.array(got) / lim)) <= 1 + 1e-15
            elif lim == 0.0:
                assert not np.any(got)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.5, 30.0), st.floats(0.2, 5.0), st.floats(0.0, 3.0), st.floats(0.1, 3.0),
       st.floats(-2.0, 2.0), st.sampled_from([0.02, 0.05]), st.integers(0, 2**31))
def test_tracker_nearest_and_reference_match_the_definitions(duration, c, a, w, b, dt, seed):
    rng = np.random.default_rng(seed)
    traj = Wiggle(duration, c, a, w, b)
    fast = Tracker(traj, cruise=c * 1.2, max_accel=3.0, sample_dt=dt,
                   constant_speed=bool(seed % 2))
    slow = Tracker(traj, cruise=c * 1.2, max_accel=3.0, sample_dt=dt,
                   constant_speed=bool(seed % 2))
    q = traj.position(0.0)
    for _ in range(60):
        # a vehicle near the path, sometimes jumping, sometimes standing still
        if rng.random() < 0.8:
            s = min(fast.progress + rng.uniform(-0.1, 0.4), duration)
            q = traj.position(s) + rng.normal(0.0, rng.choice([0.01, 0.3, 3.0]), 3)
        lo, hi = fast.progress, min(fast.progress + fast.window, fast.duration)
        t_near = fast.nearest(q)
        assert t_near == nearest_def(fast.times, fast.pos, q, lo, hi)
        wide = float(rng.uniform(0.0, fast.progress + 1e-9)), fast.duration  # as _replan asks
        assert fast.nearest_between(q, *wide) == nearest_def(fast.times, fast.pos, q, *wide)
        v_fast, near_fast = fast.reference(q)
        v_slow, near_slow = reference_def(slow, q)
        assert fast.progress == slow.progress
        assert same(near_fast, near_slow)
        # the compiled reference takes its norms as plain sums, numpy by BLAS: an ulp or two
        tol = 1e-15 * float(np.linalg.norm(v_slow))  # a few ulps of the vector's size
        assert np.all(np.abs(v_fast - v_slow) <= tol), (v_fast, v_slow)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31))
def test_nearest_is_the_nearest_point_of_the_window(seed):
    rng = np.random.default_rng(seed)
    traj = Wiggle(10.0, 1.0, 2.0, 2.0, 0.5)
    tr = Tracker(traj, cruise=1.0, max_accel=3.0)
    tr.progress = float(rng.uniform(0.0, 9.0))
    q = rng.uniform(-3.0, 10.0, 3)
    lo, hi = tr.progress, min(tr.progress + tr.window, tr.duration)
    t = tr.nearest(q)
    assert lo <= t <= hi
    if lo < t < hi:  # not clamped: nearest on the samples' segments that cover the window
        i0 = int(np.searchsorted(tr.times, lo, side="right")) - 1
        i1 = int(np.searchsorted(tr.times, hi, side="left"))
        ts = np.linspace(tr.times[i0], tr.times[i1], 4001)
        dense = np.array([tr.state(x)[0] for x in ts])
        best = float(np.min(np.linalg.norm(dense - q, axis=1)))
        assert float(np.linalg.norm(tr.state(t)[0] - q)) <= best + 1e-9


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.5, 20.0), st.floats(0.5, 20.0))
def test_rate_limiter_matches_its_definition(seed, max_speed, max_accel):
    rng = np.random.default_rng(seed)
    fast, slow = RateLimiter(max_speed, max_accel), RateLimiterDef(max_speed, max_accel)
    t = 0.0
    measured = rng.normal(0.0, max_speed, 3)
    for k in range(40):
        t += float(rng.choice([0.02, 0.0, -0.01, 0.3, 0.011]))
        target = rng.normal(0.0, 2.0 * max_speed, 3)
        if k % 13 == 5:
            target[k % 3] = np.nan
        tk = math.nan if k == 17 else t
        a, b = fast(tk, target, measured), slow(tk, target, measured)
        # compiled: norms as plain sums (numpy: BLAS), an ulp or two per step; the
        # definition then continues from the same command, so nothing accumulates
        assert np.all(np.abs(a - b) <= 1e-15 * max_speed), (a, b)
        slow.v_prev = a.copy()
        assert float(np.linalg.norm(a)) <= max_speed * (1 + 1e-9)
