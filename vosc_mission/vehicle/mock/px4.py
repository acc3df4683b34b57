"""PX4 conventions the mock copies: flight modes, landed states, parameters.

Pure data and arithmetic (no pymavlink): custom_mode encoding, PX4's bytewise encoding
of integer parameters into PARAM_VALUE's float field.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

# PX4 main modes and AUTO sub modes (custom_mode = sub << 24 | main << 16).
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word for a (main, sub) mode pair."""
    return (sub << 24) | (main << 16)


def split_custom_mode(value: int) -> tuple[int, int]:
    """(main, sub) from a PX4 custom_mode word."""
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


OFFBOARD = custom_mode(MAIN_OFFBOARD)
HOLD = custom_mode(MAIN_AUTO, SUB_LOITER)  # AUTO_LOITER
TAKEOFF = custom_mode(MAIN_AUTO, SUB_TAKEOFF)
LAND = custom_mode(MAIN_AUTO, SUB_LAND)
RTL = custom_mode(MAIN_AUTO, SUB_RTL)

MODE_NAMES = {OFFBOARD: "OFFBOARD", HOLD: "HOLD", TAKEOFF: "TAKEOFF", LAND: "LAND", RTL: "RTL"}

# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, LANDED_TAKEOFF, LANDING = 0, 1, 2, 3, 4
LANDED_NAMES = {ON_GROUND: "ON_GROUND", IN_AIR: "IN_AIR", LANDED_TAKEOFF: "TAKEOFF",
                LANDING: "LANDING", LANDED_UNDEFINED: "UNDEFINED"}

# MAV_PARAM_TYPE
PARAM_INT32 = 6
PARAM_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    kind: int  # PARAM_INT32 or PARAM_REAL32
    lo: float
    hi: float
    doc: str


# The parameters the mock knows, with PX4's defaults (units in the doc strings).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, PARAM_REAL32, 0.0, 1000.0, "takeoff altitude, m"),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, PARAM_REAL32, 0.0, 20.0, "max horizontal speed, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, PARAM_REAL32, 0.5, 8.0, "max climb rate, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, PARAM_REAL32, 0.5, 4.0, "max descent rate, m/s"),
    ParamSpec("MPC_ACC_HOR", 3.0, PARAM_REAL32, 0.5, 15.0, "max acceleration, m/s^2"),
    ParamSpec("MPC_ACC_HOR_MAX", 5.0, PARAM_REAL32, 2.0, 15.0,
              "max horizontal acceleration (auto modes), m/s^2"),
    ParamSpec("MPC_ACC_UP_MAX", 4.0, PARAM_REAL32, 2.0, 15.0, "max upward acceleration, m/s^2"),
    ParamSpec("MPC_ACC_DOWN_MAX", 3.0, PARAM_REAL32, 2.0, 15.0,
              "max downward acceleration, m/s^2"),
    ParamSpec("MPC_JERK_AUTO", 4.0, PARAM_REAL32, 1.0, 80.0, "auto-mode jerk limit, m/s^3"),
    ParamSpec("MPC_TILTMAX_AIR", 45.0, PARAM_REAL32, 20.0, 89.0, "max tilt in flight, deg"),
    ParamSpec("MPC_TKO_SPEED", 1.5, PARAM_REAL32, 1.0, 5.0, "takeoff climb rate, m/s"),
    ParamSpec("MPC_LAND_SPEED", 0.7, PARAM_REAL32, 0.6, 4.0, "landing descent rate, m/s"),
    ParamSpec("MPC_LAND_ALT1", 10.0, PARAM_REAL32, 0.0, 122.0, "slow-down start altitude, m"),
    ParamSpec("MPC_LAND_ALT2", 5.0, PARAM_REAL32, 0.0, 122.0, "MPC_LAND_SPEED below, m"),
    ParamSpec("COM_OF_LOSS_T", 1.0, PARAM_REAL32, 0.0, 60.0, "offboard loss timeout, s"),
    ParamSpec("COM_RCL_EXCEPT", 4.0, PARAM_INT32, 0.0, 31.0, "RC loss exceptions bitmask"),
    ParamSpec("COM_DISARM_LAND", 2.0, PARAM_REAL32, -1.0, 20.0, "auto-disarm after landing, s"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, PARAM_REAL32, -1.0, 60.0, "auto-disarm if no takeoff, s"),
    ParamSpec("RTL_RETURN_ALT", 10.0, PARAM_REAL32, 0.0, 150.0, "RTL altitude, m"),
    # Failsafe choices, PX4's defaults; read by `vosc check`. The mock's own reaction to
    # offboard loss is always Hold, whatever COM_OBL_RC_ACT says (docs/mock-vehicle.md).
    ParamSpec("COM_OBL_RC_ACT", 0.0, PARAM_INT32, 0.0, 7.0, "offboard loss action (0 = Position)"),
    ParamSpec("NAV_DLL_ACT", 0.0, PARAM_INT32, 0.0, 6.0, "data link loss action (0 = disabled)"),
    ParamSpec("COM_DL_LOSS_T", 10.0, PARAM_INT32, 5.0, 300.0, "data link loss timeout, s"),
    ParamSpec("RTL_DESCEND_ALT", 10.0, PARAM_REAL32, 0.0, 500.0, "RTL descent altitude, m"),
)


def encode_param(value: float, kind: int) -> float:
    """Value for PARAM_VALUE.param_value: PX4 puts int32 bytes into the float field."""
    if kind == PARAM_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(raw: float, kind: int) -> float:
    """Inverse of encode_param (PARAM_SET.param_value -> value)."""
    if kind == PARAM_INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


class Params:
    """The mock's parameter table, in PARAM_SPECS order (the MAVLink param_index)."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self.specs = {s.name: s for s in PARAM_SPECS}
        self.order = [s.name for s in PARAM_SPECS]
        self.values = {s.name: float(s.default) for s in PARAM_SPECS}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __len__(self) -> int:
        return len(self.order)

    def index(self, name: str) -> int:
        return self.order.index(name)

    def set(self, name: str, value: float) -> float:
        """Set a parameter (clamped to its range; ints rounded). Raises KeyError/ValueError."""
        spec = self.specs[name]
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{name}: non-finite value {value!r}")
        value = min(max(value, spec.lo), spec.hi)
        if spec.kind == PARAM_INT32:
            value = float(round(value))
        self.values[name] = value
        return value
