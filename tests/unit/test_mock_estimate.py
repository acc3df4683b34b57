"""The mock's estimate error: a second-order Gauss-Markov process of known statistics."""

import math

import numpy as np
import pytest

from vosc_mission.vehicle.mock.estimate import EstimateError

DT = 0.05  # s


def _run(sigma: float, time: float, steps: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    err = EstimateError(sigma, time, np.random.default_rng(seed))
    pos, vel = np.empty((steps, 3)), np.empty((steps, 3))
    for k in range(steps):
        err.advance(k * DT)
        pos[k], vel[k] = err.position, err.velocity
    return pos, vel


def test_starts_at_the_truth_and_holds_between_steps() -> None:
    err = EstimateError(0.3, 2.0, np.random.default_rng(0))
    err.advance(10.0)
    assert np.all(err.position == 0.0) and np.all(err.velocity == 0.0)
    err.advance(10.5)
    p = err.position
    assert np.any(p != 0.0)
    err.advance(10.5)  # no time passed: no change
    err.advance(10.4)  # a clock that steps back: no change
    assert np.array_equal(err.position, p)


def test_stationary_std_dev_rate_and_correlation_time() -> None:
    sigma, time = 0.21, 2.0
    pos, vel = _run(sigma, time, 60_000)
    pos, vel = pos[2000:], vel[2000:]  # past the start-up transient (5 T)
    # ~1000 correlation times of samples: the std devs to within ~10 %
    assert pos.std(axis=0) == pytest.approx([sigma] * 3, rel=0.12)
    assert vel.std(axis=0) == pytest.approx([sigma / time] * 3, rel=0.12)
    # the velocity error is the position error's rate
    rate = np.diff(pos, axis=0) / DT
    assert np.corrcoef(rate[:, 0], vel[1:, 0])[0, 1] > 0.99
    # autocorrelation (1 + t/T) exp(-t/T): 0.74 at t = T, 0.41 at 2 T
    x = pos[:, 1] - pos[:, 1].mean()
    for lag_s in (time, 2.0 * time):
        k = int(round(lag_s / DT))
        rho = float(np.mean(x[:-k] * x[k:]) / x.var())
        assert rho == pytest.approx((1 + lag_s / time) * math.exp(-lag_s / time), abs=0.12)


def test_zero_sigma_is_the_truth_and_bad_parameters_are_refused() -> None:
    pos, vel = _run(0.0, 2.0, 100)
    assert not pos.any() and not vel.any()
    for sigma, time in ((-0.1, 2.0), (0.2, 0.0), (math.nan, 1.0)):
        with pytest.raises(ValueError):
            EstimateError(sigma, time, np.random.default_rng(0))
