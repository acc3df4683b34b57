"""Optional higher-fidelity plant: a rotorpy quadrotor (rigid body, rotors, drag).

Install with the `quad` extra (`pip install 'vosc-mission[quad]'`). Drop-in for
`core.plant.point_mass_step` in the mock's FlightModel (`--plant quad`): rotorpy's own
velocity controller (`cmd_vel`, gain 1/lag) tracks the commanded velocity, which is first
limited so that the commanded acceleration stays within `max_accel`. rotorpy works in a
z-up world frame: the mission's ENU, converted through core/frames.
"""

from __future__ import annotations

import numpy as np

from vosc_mission.core.frames import enu_to_ned, ned_to_enu


class RotorpyPlant:
    """Callable with point_mass_step's signature; keeps attitude, rates and rotor speeds."""

    def __init__(self, lag: float = 0.1, aero: bool = True) -> None:
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor

        params = dict(quad_params, k_v=1.0 / max(lag, 1e-3))
        hover = float(np.sqrt(params["mass"] * 9.81 / (params["num_rotors"] * params["k_eta"])))
        self.state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
                      "w": np.zeros(3), "wind": np.zeros(3),
                      "rotor_speeds": np.full(params["num_rotors"], hover)}
        self.k_v = params["k_v"]
        self.vehicle = Multirotor(params, initial_state=dict(self.state),
                                  control_abstraction="cmd_vel", aero=aero, enable_ground=False,
                                  integrator_kwargs={"method": "RK23", "rtol": 1e-3,
                                                     "atol": 1e-6})

    def __call__(self, position: np.ndarray, velocity: np.ndarray, velocity_cmd: np.ndarray,
                 dt: float, max_accel: float, lag: float = 0.1,
                 accel_bias: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance dt seconds from NED position/velocity tracking velocity_cmd (NED m/s)."""
        v_enu = ned_to_enu(velocity)
        err = ned_to_enu(velocity_cmd) - v_enu
        limit = max_accel / self.k_v  # a = k_v * err stays within max_accel
        norm = float(np.linalg.norm(err))
        if norm > limit:
            err = err * (limit / norm)
        st = dict(self.state, x=ned_to_enu(position), v=v_enu)
        if position[2] >= 0.0:  # resting on the ground: level, not rotating
            st["q"], st["w"] = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
        new = self.vehicle.step(st, {"cmd_v": v_enu + err}, dt)
        if accel_bias is not None:  # wind as an acceleration bias, like the point mass
            bias = ned_to_enu(accel_bias)
            new["x"] = new["x"] + 0.5 * bias * dt * dt
            new["v"] = new["v"] + bias * dt
        self.state = new
        v_new = enu_to_ned(new["v"])
        return enu_to_ned(new["x"]), v_new, (v_new - np.asarray(velocity, float)) / dt
