"""The mock's flight logic: PX4-like modes, arming rules and controllers over a point mass.

Pure: every method takes the monotonic time `now` (s) as an argument; no sockets, no
clock. State is in PX4's local NED frame (m, m/s), ground at down = 0. The MAVLink layer
(server.py) turns messages into these calls and these states into telemetry.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vosc_mission.core.plant import point_mass_step
from vosc_mission.vehicle.mock import px4

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4

# MAV_FRAME values accepted for SET_POSITION_TARGET_LOCAL_NED.
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9
SETPOINT_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)

# POSITION_TARGET_TYPEMASK bits (set = ignore).
IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11

GRAVITY = 9.81  # m/s^2
POS_GAIN = 1.0  # 1/s, position controller gain (hold, takeoff, land, position setpoints)
YAW_RATE_MAX = math.radians(90.0)  # rad/s
LIFTOFF_CLIMB = 0.3  # m/s, commanded climb rate that lifts a landed vehicle off
TAKEOFF_TOLERANCE = 0.15  # m, takeoff done within this of the target altitude
RCL_EXCEPT_OFFBOARD = 4  # COM_RCL_EXCEPT bit 2: RC loss ignored in offboard
FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 that bypasses checks


@dataclass
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED, resolved to the local NED frame at receipt."""

    time: float  # s, monotonic receipt time
    type_mask: int
    position: np.ndarray  # (3,) m NED (NaN on ignored axes)
    velocity: np.ndarray  # (3,) m/s NED (NaN on ignored axes)
    acceleration: np.ndarray  # (3,) m/s^2 NED (NaN on ignored axes)
    yaw: float | None  # rad, 0 = north
    yaw_rate: float | None  # rad/s


@dataclass
class Event:
    """Something the vehicle says (STATUSTEXT): MAV_SEVERITY and text."""

    severity: int
    text: str


@dataclass
class FlightModel:
    """A PX4-flavoured multicopter: modes, arming, takeoff/land/hold/offboard/RTL."""

    position: np.ndarray  # (3,) m NED
    params: px4.Params
    lag: float = 0.1  # s, velocity response time constant
    healthy_at: float = 0.0  # s monotonic; arming refused before (sensors warming up)
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0  # rad, 0 = north
    armed: bool = False
    mode: int = px4.HOLD
    landed: int = px4.ON_GROUND
    wind: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2 NED bias
    refuse_arm: bool = False
    refuse_offboard: bool = False
    setpoint: Setpoint | None = None
    offboard_started_at: float | None = None  # s monotonic, first OFFBOARD entry
    plant: Callable | None = None  # point_mass_step's signature; None = point_mass_step
    takeoff_delay: float = 0.0  # s, takeoff command to lift-off (px4 plant: spool-up)
    # m NED, the estimate's error (estimate minus truth): PX4's position control, as its
    # modes' targets, acts on its estimate, so the mock's does too (zero: on the truth)
    estimate_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    home: np.ndarray = field(init=False)
    _target: np.ndarray = field(init=False)  # position target of the auto modes
    _armed_at: float = 0.0
    _landed_at: float | None = None
    _spool_until: float = -math.inf  # s monotonic, takeoff waits on the ground until then
    _took_off: bool = False
    _rtl_landing: bool = False
    _yaw_target: float = 0.0

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, float).copy()
        self.home = self.position.copy()
        self._target = self.position.copy()

    # ----------------------------------------------------------------- queries
    @property
    def estimated(self) -> np.ndarray:
        """The position the vehicle believes it is at (m NED): truth plus the estimate's
        error."""
        return self.position + self.estimate_offset

    @property
    def in_air(self) -> bool:
        return self.landed != px4.ON_GROUND

    def healthy(self, now: float) -> bool:
        return now >= self.healthy_at

    def setpoint_fresh(self, now: float, within: float = 1.0) -> bool:
        return self.setpoint is not None and now - self.setpoint.time <= within

    @property
    def mode_name(self) -> str:
        return px4.MODE_NAMES.get(self.mode, f"0x{self.mode:08x}")

    # ---------------------------------------------------------------- commands
    def arm(self, now: float, force: bool = False) -> tuple[int, Event | None]:
        if self.refuse_arm:
            return DENIED, Event(3, "Arming denied: refused by the vehicle (fault)")
        if self.armed:
            return ACCEPTED, None
        if not force and not self.healthy(now):
            return TEMPORARILY_REJECTED, Event(3, "Arming denied: preflight checks not ready")
        self.armed = True
        self._armed_at = now
        self._took_off = self.in_air
        if self.mode in (px4.LAND, px4.RTL, px4.TAKEOFF):
            self._enter_hold()
        return ACCEPTED, Event(6, "Armed")

    def disarm(self, now: float, force: bool = False) -> tuple[int, Event | None]:
        if not self.armed:
            return ACCEPTED, None
        if self.in_air and not force:
            return DENIED, Event(3, "Disarming denied: not landed")
        self.armed = False
        return ACCEPTED, Event(6, "Disarmed")

    def takeoff(self, now: float, altitude_amsl: float, home_amsl: float) -> tuple[int, Event | None]:
        """NAV_TAKEOFF: param 7 (AMSL, m) when finite, else MIS_TAKEOFF_ALT above home."""
        if not self.armed:
            return DENIED, Event(3, "Takeoff denied: disarmed")
        rel = self.params["MIS_TAKEOFF_ALT"]
        if math.isfinite(altitude_amsl):
            rel = altitude_amsl - home_amsl
        if rel <= 0.0:
            return DENIED, Event(3, f"Takeoff denied: altitude {rel:.1f} m not above home")
        self.mode = px4.TAKEOFF
        est = self.estimated
        self._target = np.array([est[0], est[1], self.home[2] - rel])
        if not self.in_air:
            self.landed = px4.LANDED_TAKEOFF
            self._took_off = True
            self._landed_at = None
            self._spool_until = now + self.takeoff_delay
        return ACCEPTED, Event(6, f"Takeoff to {rel:.1f} m above home")

    def land(self, now: float) -> tuple[int, Event | None]:
        self.mode = px4.LAND
        self._target = self.estimated
        if self.in_air:
            self.landed = px4.LANDING
        return ACCEPTED, None

    def return_to_launch(self, now: float) -> tuple[int, Event | None]:
        if not self.armed or not self.in_air:
            return DENIED, Event(3, "RTL denied: not flying")
        self.mode = px4.RTL
        self._rtl_landing = False
        alt = max(-self.estimated[2], self.params["RTL_RETURN_ALT"])
        self._target = np.array([self.home[0], self.home[1], -alt])
        return ACCEPTED, Event(6, "Returning to launch")

    def set_mode(self, now: float, main: int, sub: int) -> tuple[int, Event | None]:
        """DO_SET_MODE with the PX4 custom main/sub mode."""
        mode = px4.custom_mode(main, sub if main == px4.MAIN_AUTO else 0)
        if mode == px4.OFFBOARD:
            return self.start_offboard(now)
        if mode == px4.HOLD:
            self._enter_hold()
            return ACCEPTED, None
        if mode == px4.LAND:
            return self.land(now)
        if mode == px4.TAKEOFF:
            return self.takeoff(now, math.nan, 0.0)
        if mode == px4.RTL:
            return self.return_to_launch(now)
        return DENIED, Event(3, f"Mode change denied: main {main} sub {sub} not available")

    def start_offboard(self, now: float) -> tuple[int, Event | None]:
        if self.refuse_offboard:
            return DENIED, Event(3, "Switching to Offboard denied (fault)")
        if not self.setpoint_fresh(now):
            return DENIED, Event(3, "Switching to Offboard denied: no setpoint stream")
        if not int(self.params["COM_RCL_EXCEPT"]) & RCL_EXCEPT_OFFBOARD:
            # The mock has no RC: PX4 would fail safe at once unless RC loss is excepted.
            return DENIED, Event(3, "Offboard denied: no RC, COM_RCL_EXCEPT lacks bit 2")
        if self.mode != px4.OFFBOARD and self.offboard_started_at is None:
            self.offboard_started_at = now
        self.mode = px4.OFFBOARD
        return ACCEPTED, None

    def receive_setpoint(self, sp: Setpoint) -> None:
        self.setpoint = sp

    def _enter_hold(self) -> None:
        """Hold where a maximal braking stops the vehicle."""
        self.mode = px4.HOLD
        a = max(self.params["MPC_ACC_HOR"], 0.1)
        stop = self.velocity * np.abs(self.velocity) / (2.0 * a)
        self._target = self.estimated + stop
        if not self.in_air:
            self._target = self.estimated

    # ------------------------------------------------------------------ physics
    def step(self, now: float, dt: float) -> list[Event]:
        """Advance by dt seconds (ending at `now`); returns what the vehicle says."""
        events: list[Event] = []
        if (
            self.mode == px4.OFFBOARD
            and self.setpoint is not None
            and now - self.setpoint.time > self.params["COM_OF_LOSS_T"]
        ):
            self._enter_hold()
            events.append(Event(2, "Failsafe: offboard control lost, switching to Hold"))
        if not self.armed:
            self._step_unpowered(dt)
        else:
            cmd = self._limit(self._velocity_command(now))
            if not self.in_air:
                self._step_landed(now, cmd)
            elif self.mode == px4.TAKEOFF and now < self._spool_until:
                self.velocity = np.zeros(3)  # spooling up on the ground
                self.acceleration = np.zeros(3)
            else:
                extra = ({"accel_ff": self._feedforward()}
                         if getattr(self.plant, "uses_feedforward", False) else {})
                self.position, self.velocity, self.acceleration = (self.plant or point_mass_step)(
                    self.position, self.velocity, cmd, dt,
                    max_accel=self.params["MPC_ACC_HOR"], lag=self.lag, accel_bias=self.wind,
                    **extra,
                )
                self._ground_contact(now, cmd)
            self._step_yaw(dt)
        events.extend(self._mode_transitions(now))
        events.extend(self._auto_disarm(now))
        return events

    def _step_unpowered(self, dt: float) -> None:
        if self.in_air:  # motors off in the air: free fall
            self.acceleration = np.array([0.0, 0.0, GRAVITY])
            new_v = self.velocity + self.acceleration * dt
            self.position = self.position + 0.5 * (self.velocity + new_v) * dt
            self.velocity = new_v
            if self.position[2] >= 0.0:
                self._touch_down(None)
        else:
            self.velocity = np.zeros(3)
            self.acceleration = np.zeros(3)

    def _step_landed(self, now: float, cmd: np.ndarray) -> None:
        """On the ground: horizontal commands are ignored; a climb command lifts off."""
        self.acceleration = np.zeros(3)
        self.velocity = np.zeros(3)
        if cmd[2] < -LIFTOFF_CLIMB:
            self.landed = px4.LANDED_TAKEOFF if self.mode == px4.TAKEOFF else px4.IN_AIR
            self._took_off = True
            self._landed_at = None
            self.velocity = np.array([0.0, 0.0, -0.1])

    def _ground_contact(self, now: float, cmd: np.ndarray) -> None:
        if self.position[2] < 0.0:
            return
        if cmd[2] >= -LIFTOFF_CLIMB:  # not trying to climb: landed
            self._touch_down(now)
        else:
            self.position[2] = 0.0
            self.velocity[2] = min(self.velocity[2], 0.0)

    def _touch_down(self, now: float | None) -> None:
        self.position[2] = 0.0
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.landed = px4.ON_GROUND
        self._landed_at = now
        self._target = self.position.copy()
        reset = getattr(self.plant, "reset", None)
        if reset is not None:
            reset()

    def _velocity_command(self, now: float) -> np.ndarray:
        if self.mode == px4.OFFBOARD and self.setpoint is not None:
            return self._offboard_command(self.setpoint)
        if self.mode == px4.LAND or (self.mode == px4.RTL and self._rtl_landing):
            cmd = self._track(self._target)
            cmd[2] = self._land_speed()
            return cmd
        cmd = self._track(self._target)
        if self.mode == px4.TAKEOFF:
            cmd[2] = max(cmd[2], -self.params["MPC_TKO_SPEED"])
        return cmd

    def _land_speed(self) -> float:
        """PX4's descent profile: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1, MPC_LAND_SPEED
        below MPC_LAND_ALT2, linear in between (m/s, down positive)."""
        alt = -self.estimated[2]
        hi, lo = self.params["MPC_LAND_ALT1"], self.params["MPC_LAND_ALT2"]
        fast, slow = self.params["MPC_Z_VEL_MAX_DN"], self.params["MPC_LAND_SPEED"]
        if alt <= lo or hi <= lo:
            return slow
        if alt >= hi:
            return max(fast, slow)
        return slow + (max(fast, slow) - slow) * (alt - lo) / (hi - lo)

    def _track(self, target: np.ndarray) -> np.ndarray:
        """Position controller: P gain, speed bounded by what braking allows."""
        err = np.asarray(target, float) - self.estimated
        dist = float(np.linalg.norm(err))
        if dist < 1e-9:
            return np.zeros(3)
        a = max(self.params["MPC_ACC_HOR"], 0.1)
        speed = min(POS_GAIN * dist, math.sqrt(2.0 * 0.5 * a * dist))
        return err / dist * speed

    def _feedforward(self) -> np.ndarray:
        """The offboard setpoint's acceleration (NED, m/s^2) on the axes whose velocity it
        sets, as PX4 adds it to its velocity controller; zeros otherwise."""
        sp = self.setpoint
        if self.mode != px4.OFFBOARD or sp is None:
            return np.zeros(3)
        use = np.isfinite(sp.acceleration) & np.isfinite(sp.velocity)
        return np.where(use, np.nan_to_num(sp.acceleration), 0.0)

    def _offboard_command(self, sp: Setpoint) -> np.ndarray:
        pos_ok = np.isfinite(sp.position)
        vel_ok = np.isfinite(sp.velocity)
        acc_ok = np.isfinite(sp.acceleration)
        track = self._track(np.where(pos_ok, sp.position, self.estimated))
        cmd = np.where(vel_ok, sp.velocity, 0.0) + np.where(pos_ok, track, 0.0)
        only_acc = acc_ok & ~pos_ok & ~vel_ok
        cmd = np.where(only_acc, self.velocity + sp.acceleration * self.lag, cmd)
        if sp.yaw is not None:
            self._yaw_target = sp.yaw
        elif sp.yaw_rate is not None:
            self._yaw_target = self.yaw + sp.yaw_rate * 0.5
        return cmd

    def _limit(self, cmd: np.ndarray) -> np.ndarray:
        cmd = np.array(cmd, float)
        h = float(np.hypot(cmd[0], cmd[1]))
        vmax = self.params["MPC_XY_VEL_MAX"]
        if h > vmax:
            cmd[:2] *= vmax / h
        cmd[2] = min(max(cmd[2], -self.params["MPC_Z_VEL_MAX_UP"]), self.params["MPC_Z_VEL_MAX_DN"])
        return cmd

    def _step_yaw(self, dt: float) -> None:
        err = math.remainder(self._yaw_target - self.yaw, 2.0 * math.pi)
        step = max(-YAW_RATE_MAX * dt, min(YAW_RATE_MAX * dt, err))
        self.yaw = math.remainder(self.yaw + step, 2.0 * math.pi)

    def _mode_transitions(self, now: float) -> list[Event]:
        if self.mode == px4.TAKEOFF and self.in_air:
            if abs(self.estimated[2] - self._target[2]) < TAKEOFF_TOLERANCE:
                self.landed = px4.IN_AIR
                self.mode = px4.HOLD  # PX4 loiters once the takeoff altitude is reached
                self._target = self._target.copy()
                return [Event(6, "Takeoff complete, holding")]
        if self.mode == px4.RTL and not self._rtl_landing and self.in_air:
            if float(np.hypot(*(self.estimated[:2] - self._target[:2]))) < 0.5:
                self._rtl_landing = True
                self._target = self.estimated
                self.landed = px4.LANDING
        if self.mode == px4.LAND and self.in_air:
            self.landed = px4.LANDING
        if self.mode not in (px4.LAND, px4.RTL, px4.TAKEOFF) and self.landed in (
            px4.LANDING, px4.LANDED_TAKEOFF
        ):
            self.landed = px4.IN_AIR
        return []

    def _auto_disarm(self, now: float) -> list[Event]:
        if not self.armed or self.in_air:
            return []
        land_t = self.params["COM_DISARM_LAND"]
        pre_t = self.params["COM_DISARM_PRFLT"]
        if self._took_off and land_t >= 0.0:
            if self._landed_at is None:
                self._landed_at = now
            if now - self._landed_at >= land_t:
                self.armed = False
                return [Event(6, "Disarmed by landing")]
        elif not self._took_off and pre_t > 0.0 and now - self._armed_at >= pre_t:
            self.armed = False
            return [Event(6, "Disarmed by auto preflight disarming")]
        return []
