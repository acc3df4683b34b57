"""Velocity step scripts and the fits of a vehicle's response to them (pure numpy/scipy).

A script is a list of segments (duration s, commanded NED velocity m/s) flown in offboard
after a takeoff. A flight record holds the commanded setpoints and the flown velocity,
both stamped on one clock (s). `step_fits` cuts the record at every step on one axis and
fits, per step: dead time, first-order time constant, overshoot, the fraction of the step
reached 5 s after it, and the largest acceleration flown. Used by
`python -m tests.px4.step_response` (docs/px4-response.md) and the conformance test.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import least_squares

AXES = ("north", "east", "down")


@dataclass(frozen=True)
class Segment:
    """Hold `velocity` (m/s NED) for `duration` s."""

    duration: float
    velocity: tuple[float, float, float]


def _axis_steps(axis: int, levels: list[tuple[float, float]]) -> list[Segment]:
    out = []
    for value, dur in levels:
        v = [0.0, 0.0, 0.0]
        v[axis] = value
        out.append(Segment(dur, (v[0], v[1], v[2])))
    return out


# The identification script: 0->2, 2->0, 0->5, 5->0, 2->-2 m/s north then east; 1 and 3 m/s
# up, 1 and 2 m/s down, every level held long enough to read the value 5 s after the step.
HORIZONTAL_LEVELS = [(0.0, 4.0), (2.0, 7.0), (0.0, 6.0), (5.0, 8.0), (0.0, 7.0), (2.0, 6.0),
                     (-2.0, 8.0), (0.0, 6.0)]
VERTICAL_LEVELS = [(0.0, 3.0), (-1.0, 6.0), (0.0, 5.0), (-3.0, 6.0), (0.0, 6.0), (1.0, 6.5),
                   (0.0, 5.0), (2.0, 6.5), (0.0, 6.0)]
IDENT_SCRIPT: tuple[Segment, ...] = tuple(
    _axis_steps(0, HORIZONTAL_LEVELS) + _axis_steps(1, HORIZONTAL_LEVELS)
    + _axis_steps(2, VERTICAL_LEVELS)
)

# The conformance script (short: under a minute of offboard flight).
CONFORMANCE_SCRIPT: tuple[Segment, ...] = tuple(
    _axis_steps(0, [(0.0, 2.0), (3.0, 6.0), (0.0, 5.0)])
    + _axis_steps(1, [(-2.0, 5.5), (0.0, 5.0)])
    + _axis_steps(2, [(-2.0, 5.0), (0.0, 4.0), (1.0, 5.0), (0.0, 4.0)])
)


def script_duration(script: tuple[Segment, ...]) -> float:
    """Total duration of a script, s."""
    return float(sum(s.duration for s in script))


def command_at(script: tuple[Segment, ...], t: float) -> np.ndarray:
    """Commanded NED velocity (m/s) at script time t (s); the last segment after the end."""
    acc = 0.0
    for seg in script:
        acc += seg.duration
        if t < acc:
            return np.array(seg.velocity, float)
    return np.array(script[-1].velocity, float)


@dataclass
class Record:
    """One flight: commanded setpoints and flown velocity on one clock (s).

    cmd: (N, 4) time, commanded NED velocity (m/s). flown: (M, 4) time, NED velocity
    (m/s). t0: script start time.
    """

    cmd: np.ndarray
    flown: np.ndarray
    t0: float


@dataclass
class StepFit:
    """The response to one step on one axis. Times in s, velocities m/s, accel m/s^2."""

    axis: str
    t: float  # s after the script start
    v_from: float  # commanded before
    v_to: float  # commanded after
    v_before: float  # flown just before the step
    dead_time: float  # first-order-plus-dead-time fit
    tau: float  # its time constant
    gain: float  # its gain (fraction of the step)
    t10: float  # first time 10 % of the step was flown
    t90: float  # first time 90 % of the step was flown (nan: never)
    overshoot_pct: float  # peak beyond the commanded value, % of the step
    ratio_5s: float  # fraction of the step flown 5 s after it (nan: held < 5 s)
    max_accel: float  # largest |dv/dt| on this axis during the step
    rms_fit: float  # RMS residual of the fit, fraction of the step

    def row(self) -> dict:
        return asdict(self)


def _slope(t: np.ndarray, v: np.ndarray, half: int = 2) -> np.ndarray:
    """dv/dt by a centred least-squares line over 2*half+1 samples."""
    out = np.full(len(v), np.nan)
    for i in range(half, len(v) - half):
        tt, vv = t[i - half:i + half + 1], v[i - half:i + half + 1]
        tc = tt - tt.mean()
        den = float(np.dot(tc, tc))
        if den > 0:
            out[i] = float(np.dot(tc, vv - vv.mean()) / den)
    return out


def fopdt(t: np.ndarray, gain: float, dead: float, tau: float) -> np.ndarray:
    """First order plus dead time: fraction of a unit step at times t (s)."""
    x = np.clip(t - dead, 0.0, None)
    return gain * (1.0 - np.exp(-x / max(tau, 1e-3)))


def _steps(cmd: np.ndarray) -> list[tuple[float, int, float, float]]:
    """(time, axis, from, to) of every change of the commanded velocity on one axis."""
    out = []
    for i in range(1, len(cmd)):
        d = cmd[i, 1:] - cmd[i - 1, 1:]
        moved = np.flatnonzero(np.abs(d) > 1e-6)
        if len(moved) == 1:
            a = int(moved[0])
            out.append((float(cmd[i, 0]), a, float(cmd[i - 1, 1 + a]), float(cmd[i, 1 + a])))
    return out


def step_fits(rec: Record, fit_window: float = 5.0) -> list[StepFit]:
    """Fit every single-axis step of a record (see StepFit)."""
    steps = _steps(rec.cmd)
    t_end = float(rec.cmd[-1, 0])
    fits = []
    for k, (ts, a, v_from, v_to) in enumerate(steps):
        t_next = steps[k + 1][0] if k + 1 < len(steps) else t_end
        tf, vf = rec.flown[:, 0], rec.flown[:, 1 + a]
        pre = (tf >= ts - 0.5) & (tf < ts)
        win = (tf >= ts) & (tf < t_next)
        if pre.sum() < 2 or win.sum() < 10:
            continue
        v_b = float(np.mean(vf[pre]))
        delta = v_to - v_b
        if abs(delta) < 0.3:
            continue
        t, y = tf[win] - ts, (vf[win] - v_b) / delta
        sel = t <= fit_window
        res = least_squares(lambda p, t=t[sel], y=y[sel]: fopdt(t, *p) - y, x0=(1.0, 0.1, 0.5),
                            bounds=((0.2, 0.0, 0.01), (2.0, 2.0, 10.0)))
        gain, dead, tau = (float(x) for x in res.x)
        acc = _slope(tf[win], vf[win])
        target_y = (v_to - v_b) / delta  # 1 by construction
        over = float(np.max(y) - target_y) * 100.0
        idx10 = np.flatnonzero(y >= 0.1)
        idx90 = np.flatnonzero(y >= 0.9)
        at5 = np.flatnonzero(t >= 5.0)
        fits.append(StepFit(
            axis=AXES[a], t=ts - rec.t0, v_from=v_from, v_to=v_to, v_before=v_b,
            dead_time=dead, tau=tau, gain=gain,
            t10=float(t[idx10[0]]) if len(idx10) else float("nan"),
            t90=float(t[idx90[0]]) if len(idx90) else float("nan"),
            overshoot_pct=max(over, 0.0),
            ratio_5s=float(y[at5[0]]) if len(at5) and t_next - ts >= 5.0 else float("nan"),
            max_accel=float(np.nanmax(np.abs(acc))) if np.isfinite(acc).any() else float("nan"),
            rms_fit=float(np.sqrt(np.mean(res.fun ** 2))),
        ))
    return fits


def commanded_at(rec: Record, t: np.ndarray) -> np.ndarray:
    """(len(t), 3) commanded NED velocity in force at times t (zero-order hold)."""
    idx = np.searchsorted(rec.cmd[:, 0], t, side="right") - 1
    out = rec.cmd[np.clip(idx, 0, None), 1:].copy()
    out[idx < 0] = np.nan
    return out


@dataclass
class Tracking:
    """Commanded-vs-flown velocity over a whole script (m/s, %)."""

    err_p50: float  # |v_flown - v_cmd| percentiles over the script
    err_p99: float
    err_p99_settled: float  # only >= 2 s after the last step
    speed_overshoot_pct: float  # max over segments of (max |v_flown| / |v_cmd| - 1)
    horizontal_overshoot_pct: float  # the same for the horizontal speed only

    def row(self) -> dict:
        return asdict(self)


def tracking(rec: Record, settle: float = 2.0) -> Tracking:
    """Velocity tracking error percentiles and speed overshoot over the commanded speed."""
    t = rec.flown[:, 0]
    keep = (t >= rec.cmd[0, 0]) & (t <= rec.cmd[-1, 0])
    t, v = t[keep], rec.flown[keep, 1:]
    c = commanded_at(rec, t)
    err = np.linalg.norm(v - c, axis=1)
    change = np.r_[True, np.any(np.abs(np.diff(rec.cmd[:, 1:], axis=0)) > 1e-6, axis=1)]
    t_changes = rec.cmd[change, 0]
    last = t_changes[np.clip(np.searchsorted(t_changes, t, side="right") - 1, 0, None)]
    settled = t - last >= settle
    seg_id = np.searchsorted(t_changes, t, side="right")
    over, over_h = -np.inf, -np.inf
    for s in np.unique(seg_id):
        m = seg_id == s
        cs = c[m][0]
        if np.linalg.norm(cs) > 0.5:
            over = max(over, float(np.max(np.linalg.norm(v[m], axis=1)) / np.linalg.norm(cs)))
        if np.hypot(cs[0], cs[1]) > 0.5:
            over_h = max(over_h, float(np.max(np.hypot(v[m, 0], v[m, 1])) / np.hypot(cs[0], cs[1])))
    return Tracking(
        err_p50=float(np.percentile(err, 50)), err_p99=float(np.percentile(err, 99)),
        err_p99_settled=float(np.percentile(err[settled], 99)) if settled.any() else float("nan"),
        speed_overshoot_pct=(over - 1.0) * 100.0, horizontal_overshoot_pct=(over_h - 1.0) * 100.0,
    )


def resample(rec: Record, dt: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Flown velocity on a regular grid of script time: (times s, (N, 3) m/s)."""
    t = np.arange(0.0, float(rec.cmd[-1, 0] - rec.t0), dt)
    v = np.column_stack([np.interp(t + rec.t0, rec.flown[:, 0], rec.flown[:, 1 + a])
                         for a in range(3)])
    return t, v
