"""Acceleration feed-forward sent with each velocity setpoint, so PX4's velocity loop
follows the commands closely instead of lagging behind them.

PX4's multicopter velocity controller adds a setpoint's acceleration to the output of its
velocity PID. Three terms go there (ENU, m/s^2):
- the command's own rate of change, (v_k - v_(k-1)) / dt: a ramp is then flown without
  the lag a pure P loop leaves (measured on PX4 SITL: p99 |commanded - flown| 2.35 m/s
  velocity-only, 1.34 m/s with it, on the same 3 m/s^2 ramps);
- an integral of the velocity error (commanded - flown), bounded: the steady deficit that
  drag leaves and PX4's slow integrator takes seconds to remove (SIH flew 3.0-3.5 m/s of
  4 m/s commanded). It only changes the acceleration; the velocity setpoint, which PX4
  bounds and the cones were proven for, stays the planner's. It unwinds `unwind` times
  faster than it winds up once the vehicle flies past the command (no overshoot from a
  wound-up integral), and near the speed limit nothing accelerates the vehicle further
  along its velocity (PX4 SITL flew 6 % over max_speed without this guard).
  It winds up only while the error is small (at most `window`): a larger error is a
  transient the rate term and PX4's loop handle, or a vehicle held back. On PX4 SITL a
  vehicle that scraped the floor of the indoor room stood still for 1.8 s under a 2 m/s
  command; the integral wound to its bound, and once free PX4 flew 2.45 m/s.
- above the speed limit, a pull back of `over_gain` x the excess against the velocity
  (PX4's own velocity integrator winds up too).
Pure: dt is an argument.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FeedforwardParams:
    """Gains and bounds. Units: 1/s, m/s^2, m/s."""

    rate_gain: float = 1.0  # share of the command's rate of change sent as acceleration
    integral_gain: float = 1.0  # 1/s, m/s^2 of feed-forward per m/s of error per second
    integral_max: float = 2.0  # m/s^2 per axis, bound of the integral term
    max_accel: float = 5.0  # m/s^2, bound of the whole feed-forward (norm)
    deadband: float = 0.05  # m/s, errors below this do not integrate (hover noise)
    unwind: float = 5.0  # integral gain factor when the error opposes the integral
    speed_limit: float = float("inf")  # m/s, the mission's max_speed
    guard: float = 0.95  # share of speed_limit above which no acceleration along the velocity
    window: float = 1.0  # m/s, the integral winds up only while |error| is at most this
    over_gain: float = 3.0  # 1/s, deceleration per m/s flown over speed_limit


@dataclass(frozen=True)
class FeedforwardState:
    """What the feed-forward carries from one setpoint to the next: the integral term
    (m/s^2 per axis) and the last command (m/s; None before the first)."""

    integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    last: np.ndarray | None = None


def feedforward_step(p: FeedforwardParams, state: FeedforwardState, cmd: np.ndarray,
                     flown: np.ndarray, dt: float) -> tuple[np.ndarray, FeedforwardState]:
    """(acceleration (ENU, m/s^2) for the velocity setpoint `cmd`, the next state).
    cmd, flown: commanded and measured velocity (m/s); dt: s since the last setpoint."""
    integral = state.integral
    cmd = np.asarray(cmd, float)
    dt = max(float(dt), 1e-3)
    rate = np.zeros(3) if state.last is None else (cmd - state.last) / dt
    last = cmd.copy()
    flown = np.asarray(flown, float)
    err = cmd - flown
    if np.all(np.isfinite(err)):
        if float(np.linalg.norm(err)) > p.window:  # a transient or a stall: only unwind
            err = np.where(err * integral < 0.0, err, 0.0)
        err = np.where(np.abs(err) > p.deadband, err, 0.0)
        gain = np.where(err * integral < 0.0, p.integral_gain * p.unwind, p.integral_gain)
        step = gain * err * dt
        # unwinding stops at zero: it never turns into a push the other way by itself
        unwound = np.where((integral != 0.0) & (np.sign(integral + step)
                                                != np.sign(integral)),
                           0.0, integral + step)
        integral = np.clip(np.where(err * integral < 0.0, unwound, integral + step),
                           -p.integral_max, p.integral_max)
    acc = p.rate_gain * rate + integral
    speed = float(np.linalg.norm(flown)) if np.all(np.isfinite(flown)) else 0.0
    if speed > p.guard * p.speed_limit:
        along = float(acc @ flown) / speed
        if along > 0.0:  # only decelerating along the velocity near the limit
            acc = acc - along * flown / speed
            ahead = float(integral @ flown) / speed
            if ahead > 0.0:
                integral = integral - ahead * flown / speed
        if speed > p.speed_limit:
            acc = acc - p.over_gain * (speed - p.speed_limit) * flown / speed
    n = float(np.linalg.norm(acc))
    acc = acc * (p.max_accel / n) if n > p.max_accel else acc
    return acc, FeedforwardState(integral, last)


class AccelFeedforward:
    """Per step: acceleration feed-forward (ENU, m/s^2) for the velocity setpoint `cmd`
    (`feedforward_step` with the state kept here)."""

    def __init__(self, params: FeedforwardParams) -> None:
        self.p = params
        self.state = FeedforwardState()

    def reset(self) -> None:
        self.state = FeedforwardState()

    def __call__(self, cmd: np.ndarray, flown: np.ndarray, dt: float) -> np.ndarray:
        """cmd, flown: commanded and measured velocity (m/s); dt: s since the last setpoint."""
        acc, self.state = feedforward_step(self.p, self.state, cmd, flown, dt)
        return acc
