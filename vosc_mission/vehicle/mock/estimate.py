"""The mock's position estimate: the truth plus a slowly wandering error, as PX4's EKF.

PX4 SITL (SIH) reports a local position that wanders from SIH's true state by a few
tenths of a metre with a correlation time of seconds (measured: 0.13-0.26 m std per axis,
1/e time 3.5-5 s; docs/px4-response.md), while its ODOMETRY claims about 0.21 m. The mock
reports the truth plus such an error, of the std dev it claims (`--position-sigma`), so
the planner sees what it would see on PX4: an own position off the truth, a velocity
estimate off by the error's rate, and, in a symmetric encounter, a relative geometry that
is never exactly symmetric.

The error per axis is a second-order Gauss-Markov process: a first-order one (x1, time
constant T) smoothed by a first-order lag of the same T (x2 = the position error). Its
rate (x1 - x2) / T is the velocity error, std dev sigma / T; its autocorrelation is
(1 + t / T) exp(-t / T), 1/e at t = 2.15 T.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vosc_mission.vehicle.mock.config import MockConfig


class EstimateError:
    """Position (m) and velocity (m/s) error of the reported estimate, per NED axis.

    sigma: m std dev of the position error per axis; time: s, T above; rng: numpy
    Generator. The error starts at zero (PX4 aligns its origin at boot) and grows to its
    std dev over a few T.
    """

    def __init__(self, sigma: float, time: float, rng: np.random.Generator) -> None:
        if not (sigma >= 0.0 and time > 0.0):
            raise ValueError(f"sigma {sigma} m, time {time} s: need sigma >= 0, time > 0")
        self.sigma, self.time, self.rng = float(sigma), float(time), rng
        self._drive = np.zeros(3)  # x1, m
        self._position = np.zeros(3)  # x2, m
        self._last: float | None = None

    def advance(self, now: float) -> None:
        """Advance the error to `now` (s, any monotonic clock)."""
        if self._last is None:
            self._last = now
            return
        if now <= self._last:  # no time passed, or a clock that stepped back
            return
        dt = now - self._last
        self._last = now
        a = math.exp(-dt / self.time)
        # x1: exact OU step, stationary std sigma * sqrt(2) so that x2's is sigma
        self._drive = a * self._drive + self.sigma * math.sqrt(2.0 * (1.0 - a * a)) \
            * self.rng.standard_normal(3)
        self._position = self._drive + a * (self._position - self._drive)

    @property
    def position(self) -> np.ndarray:
        """Position error, m NED (estimate minus truth)."""
        return self._position.copy()

    @property
    def velocity(self) -> np.ndarray:
        """Velocity error, m/s NED: the position error's rate."""
        return (self._drive - self._position) / self.time


# sqrt of the chi-square quantile of 3 degrees of freedom at 0.999: the norm of a 3D
# error of std dev sigma per axis is under ERROR_NORM_P999 * sigma 99.9 % of the time.
ERROR_NORM_P999 = 4.03


def error_bound(sigma: float | None) -> float:
    """m: the estimate's error norm at its 99.9th percentile (0 when the mock reports the
    truth), what a judge of the true trajectory allows at the goal."""
    return 0.0 if sigma is None else ERROR_NORM_P999 * float(sigma)


def goal_slack(config: MockConfig) -> float:
    """m a judge of the mock's true trajectory allows at the goal: the estimate's error
    bound when the mock's estimate wanders (`estimate_drift`), else 0."""
    return error_bound(config.position_sigma) if config.estimate_drift is not None else 0.0
