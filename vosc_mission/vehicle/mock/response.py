"""The `px4` plant: PX4's velocity loop over SIH's quadrotor, as identified on PX4 SITL.

A drop-in for `core.plant.point_mass_step` in the mock's FlightModel. Per axis group
(horizontal, vertical) the commanded velocity is delayed by a dead time, a PI velocity
controller (acceleration = kp * error + ki * integral) drives an actuator lag (first order,
the time to tilt or change thrust), and a linear drag (m/s^2 per m/s) pulls the vehicle
back: so a step is followed quickly up to kp / (kp + drag) of its size, then slowly by the
integrator, which is what PX4 SITL flies (3 m/s north for 5 s: 2.4-2.6 m/s at 5 s).
Horizontal acceleration is bounded by the tilt limit (MPC_TILTMAX_AIR), vertical by
thrust; PX4's MPC_ACC_* limits only shape its auto modes, not offboard velocity setpoints.
A setpoint's acceleration feed-forward is added to the PI output, as PX4's velocity
controller adds it (delayed with its velocity).
Every figure comes from the step fits in docs/px4-response.md. Pure: time enters as dt.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class AxisResponse:
    """Identified velocity response of one axis group (docs/px4-response.md)."""

    dead_time: float  # s, command to first motion
    kp: float  # 1/s, proportional gain, m/s^2 per m/s of velocity error
    ki: float  # 1/s^2, integral gain
    drag: float  # 1/s, linear drag, m/s^2 per m/s of velocity
    actuator_lag: float  # s, first-order lag of the commanded acceleration
    integral_max: float  # m/s^2, integral contribution clamp


# Fitted on PX4 SITL (SIH quadrotor, PX4 main 02e73e3b) velocity-only step responses.
# `python -m tests.px4.fit_plant DIR` (RMS velocity residual 0.20 m/s on both groups).
# Equivalent figures, not PX4's parameters: SIH's drag and PX4's gains are lumped.
HORIZONTAL = AxisResponse(dead_time=0.12, kp=1.25, ki=0.21, drag=0.60, actuator_lag=0.10,
                          integral_max=1.84)
VERTICAL = AxisResponse(dead_time=0.02, kp=3.6, ki=1.63, drag=1.32, actuator_lag=0.066,
                        integral_max=3.7)
TILT_MAX_DEG = 45.0  # PX4 MPC_TILTMAX_AIR default, deg
VERTICAL_ACCEL_MAX = GRAVITY  # m/s^2, thrust margin either way (measured peak 7.8)
TAKEOFF_DELAY = 4.5  # s, takeoff command to lift-off (spool-up and ramp), measured


@dataclass
class Px4Response:
    """Callable with point_mass_step's signature; keeps delay line, integrators, thrust."""

    horizontal: AxisResponse = HORIZONTAL
    vertical: AxisResponse = VERTICAL
    tilt_max_deg: float = TILT_MAX_DEG
    vertical_accel_max: float = VERTICAL_ACCEL_MAX
    _queue: deque = field(default_factory=deque)  # (age s, velocity_cmd)
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2
    _accel_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2, after lag
    uses_feedforward = True  # the mock passes a setpoint's acceleration as accel_ff

    def reset(self) -> None:
        """Forget the delay line, the integrators and the actuator state (on the ground)."""
        self._queue.clear()
        self._integral = np.zeros(3)
        self._accel_cmd = np.zeros(3)

    def _delayed(self, cmd: np.ndarray, dt: float, hold: np.ndarray) -> np.ndarray:
        """The command (velocity, feed-forward: 6 values) as it was dead_time ago, per axis
        group (`hold`, the current velocity and no feed-forward, until a command that old
        exists)."""
        for item in self._queue:
            item[0] += dt
        self._queue.append([dt, np.asarray(cmd, float).copy()])
        out = np.asarray(hold, float).copy()
        for axes, resp in (([0, 1, 3, 4], self.horizontal), ([2, 5], self.vertical)):
            for age, value in reversed(self._queue):  # newest first
                if age >= resp.dead_time - 1e-9:
                    out[axes] = value[axes]
                    break
        longest = max(self.horizontal.dead_time, self.vertical.dead_time)
        while len(self._queue) > 1 and self._queue[1][0] >= longest - 1e-9:
            self._queue.popleft()
        return out

    def __call__(self, position: np.ndarray, velocity: np.ndarray, velocity_cmd: np.ndarray,
                 dt: float, max_accel: float = math.inf, lag: float = 0.1,
                 accel_bias: np.ndarray | None = None,
                 accel_ff: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance dt s from NED position (m) / velocity (m/s) towards velocity_cmd (m/s),
        with the setpoint's acceleration feed-forward `accel_ff` (m/s^2 NED) if any.

        `max_accel` and `lag` (the ideal plant's) are ignored: the identified figures
        apply. Returns (position, velocity, acceleration m/s^2).
        """
        v = np.asarray(velocity, float)
        ff = np.zeros(3) if accel_ff is None else np.nan_to_num(np.asarray(accel_ff, float))
        delayed = self._delayed(np.concatenate([velocity_cmd, ff]), dt,
                                np.concatenate([v, np.zeros(3)]))
        cmd, ff = delayed[:3], delayed[3:]
        err = cmd - v
        want = np.empty(3)
        for axes, r in (([0, 1], self.horizontal), ([2], self.vertical)):
            self._integral[axes] = np.clip(self._integral[axes] + r.ki * err[axes] * dt,
                                           -r.integral_max, r.integral_max)
            want[axes] = r.kp * err[axes] + self._integral[axes] + ff[axes]
        h = float(np.hypot(want[0], want[1]))
        a_h = GRAVITY * math.tan(math.radians(self.tilt_max_deg))
        if h > a_h:
            want[:2] *= a_h / h
        want[2] = min(max(want[2], -self.vertical_accel_max), self.vertical_accel_max)
        for axes, r in (([0, 1], self.horizontal), ([2], self.vertical)):
            k = min(dt / max(r.actuator_lag, dt), 1.0)
            self._accel_cmd[axes] += k * (want[axes] - self._accel_cmd[axes])
        drag = np.array([self.horizontal.drag, self.horizontal.drag, self.vertical.drag])
        accel = self._accel_cmd - drag * v
        if accel_bias is not None:
            accel = accel + accel_bias
        new_v = v + accel * dt
        new_p = np.asarray(position, float) + 0.5 * (v + new_v) * dt
        return new_p, new_v, accel
