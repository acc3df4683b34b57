"""Preflight decision: can this vehicle fly this mission? Pure: no I/O, no clocks.

`vosc check` reads a `VehicleReport` from the vehicle (vehicle/mavsdk_link.py `read_vehicle`) and hands
it to `assess`, which returns every reason not to fly (`fail`) and every thing worth knowing
(`warn`). The rules, with the PX4 parameter each one reads:

- health: gyro, accelerometer and magnetometer calibration, local position and the
  armable flag must be true (offboard velocity control needs a local position estimate);
  global and home position false only warn (the mission flies in a local ENU frame).
- armed: an already armed vehicle fails (fly-mission arms it itself, from the ground).
- MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN (m/s), MPC_TILTMAX_AIR (deg): the
  mission is flown inside them (vosc_mission/envelope.py): the cruise along each leg is
  lowered into PX4's box and every command is scaled into it, direction kept. What that
  costs is reported (`info`: "climb capped at 3 m/s by MPC_Z_VEL_MAX_UP: ..."); only a
  route PX4 would fly slower than MIN_CRUISE along some leg fails.
- COM_RCL_EXCEPT (bitmask): bit 2 (value 4) = Offboard ignores RC loss. Without it and
  without RC, PX4 leaves offboard at once (RC-loss failsafe).
- COM_OF_LOSS_T (s): offboard-loss timeout, sane in [OF_LOSS_MIN_S, OF_LOSS_MAX_S].
- What PX4 does when the companion dies or the link drops (`failsafe_actions`):
  COM_OBL_RC_ACT (offboard loss after COM_OF_LOSS_T; its RC modes 0-2 fall back to Return
  without RC, measured on PX4 SITL), NAV_DLL_ACT (ground link heartbeat lost for
  COM_DL_LOSS_T s), with RTL_RETURN_ALT / RTL_DESCEND_ALT (m) for Return. A Return in a
  mission with obstacles warns: it climbs, then flies a straight line home through
  whatever is in the way. Terminate or Disarm always warns. An unreadable one warns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from vosc_mission.mission import Mission

# Parameters `vosc check` reads, and what they are for.
PARAMS: dict[str, str] = {
    "MPC_XY_VEL_MAX": "m/s, horizontal velocity limit",
    "MPC_Z_VEL_MAX_UP": "m/s, climb velocity limit",
    "MPC_Z_VEL_MAX_DN": "m/s, descent velocity limit",
    "MPC_ACC_HOR": "m/s^2, horizontal acceleration of PX4's own modes (not offboard)",
    "MPC_TILTMAX_AIR": "deg, tilt limit (bounds the offboard acceleration)",
    "COM_OF_LOSS_T": "s, offboard setpoint loss timeout",
    "COM_RCL_EXCEPT": "bitmask, modes that ignore RC loss (4 = Offboard)",
    "COM_OBL_RC_ACT": "enum, action on offboard loss (the companion died)",
    "NAV_DLL_ACT": "enum, action on ground data link loss",
    "COM_DL_LOSS_T": "s, ground data link loss timeout",
    "RTL_RETURN_ALT": "m, Return climbs to at least this above home",
    "RTL_DESCEND_ALT": "m, Return descends to this above home before landing",
}
INT_PARAMS = frozenset({"COM_RCL_EXCEPT", "COM_OBL_RC_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T"})
# PX4 INT32; the rest are FLOAT. The failsafe parameters below only warn when unreadable.
FAILSAFE_PARAMS = ("COM_OBL_RC_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T", "RTL_RETURN_ALT",
                   "RTL_DESCEND_ALT")

# COM_OBL_RC_ACT (PX4 1.14+; 1.13 and older split it into COM_OBL_ACT / COM_OBL_RC_ACT).
OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land",
               5: "Hold", 6: "Terminate", 7: "Disarm"}
OBL_NEEDS_RC = frozenset({0, 1, 2})  # without RC PX4 falls back to Return (measured, SITL)
NAV_DLL_ACTIONS = {0: "nothing", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate",
                   6: "Disarm"}
OBL_FIX = "set COM_OBL_RC_ACT to 5 (Hold) or 4 (Land)"
DLL_FIX = "set NAV_DLL_ACT to 1 (Hold), 3 (Land) or 0 (disabled)"

# Health flags (MAVSDK Telemetry.Health field names) that must be true to fly.
REQUIRED_HEALTH = (
    "is_gyrometer_calibration_ok",
    "is_accelerometer_calibration_ok",
    "is_magnetometer_calibration_ok",
    "is_local_position_ok",
    "is_armable",
)
# Health flags that only warn when false.
ADVISORY_HEALTH = ("is_global_position_ok", "is_home_position_ok")

RCL_EXCEPT_OFFBOARD_BIT = 4  # COM_RCL_EXCEPT bit 2
# Lower bound: 4 periods of MAVSDK's 50 ms setpoint re-send, so jitter on a busy
# companion does not trip the failsafe. Upper bound: with the companion dead the vehicle
# flies the last setpoint this long (max_speed * COM_OF_LOSS_T metres, blind).
OF_LOSS_MIN_S = 0.2
OF_LOSS_MAX_S = 3.0
SPEED_TOLERANCE = 1e-6  # m/s (and m/s^2), float rounding of PARAM_VALUE
MIN_CRUISE = 0.3  # m/s: a route PX4's limits leave slower than this along some leg cannot fly


@dataclass(frozen=True)
class VehicleReport:
    """What the vehicle said. None = not received (with the reason in `errors`)."""

    firmware: str | None = None  # e.g. "1.15.2 (release)"
    health: dict[str, bool] = field(default_factory=dict)  # MAVSDK Health flag -> value
    flight_mode: str | None = None  # MAVSDK FlightMode name, e.g. "HOLD"
    armed: bool | None = None
    rc_available: bool | None = None
    params: dict[str, float | int | None] = field(default_factory=dict)  # name -> value
    errors: dict[str, str] = field(default_factory=dict)  # item -> why it is missing

    def to_dict(self) -> dict[str, object]:
        """JSON-ready: non-finite parameter values become None."""
        params = {
            k: (v if v is None or math.isfinite(float(v)) else None) for k, v in self.params.items()
        }
        return {
            "firmware": self.firmware,
            "health": dict(self.health),
            "flight_mode": self.flight_mode,
            "armed": self.armed,
            "rc_available": self.rc_available,
            "params": params,
            "errors": dict(self.errors),
        }


@dataclass(frozen=True)
class Finding:
    level: str  # "fail" (do not fly) | "warn" (fly, but know this) | "info"
    item: str  # what it is about: a parameter name, a health flag, "armed", ...
    message: str  # one line, with the values and the fix

    def __str__(self) -> str:
        return f"{self.level.upper()} {self.item}: {self.message}"


@dataclass(frozen=True)
class PreflightResult:
    findings: tuple[Finding, ...]

    @property
    def ready(self) -> bool:
        """True when nothing fails (warnings allowed)."""
        return not any(f.level == "fail" for f in self.findings)

    @property
    def reasons(self) -> tuple[str, ...]:
        """One line per failing finding."""
        return tuple(str(f) for f in self.findings if f.level == "fail")

    def to_dict(self) -> dict[str, object]:
        return {
            "ready": self.ready,
            "findings": [
                {"level": f.level, "item": f.item, "message": f.message} for f in self.findings
            ],
        }


def _num(report: VehicleReport, name: str, findings: list[Finding]) -> float | None:
    """The finite value of a parameter, or None with a fail finding."""
    value = report.params.get(name)
    if value is None:
        why = report.errors.get(name, "not reported")
        findings.append(Finding("fail", name, f"could not read the parameter ({why})"))
        return None
    value = float(value)
    if not math.isfinite(value):
        findings.append(Finding("fail", name, f"not a finite value ({value})"))
        return None
    return value


def _check_health(report: VehicleReport, findings: list[Finding]) -> None:
    if not report.health:
        why = report.errors.get("health", "no SYS_STATUS received")
        findings.append(Finding("fail", "health", f"no health report ({why})"))
        return
    for flag in REQUIRED_HEALTH:
        if report.health.get(flag) is not True:
            findings.append(Finding("fail", flag, "false: the vehicle is not ready to arm"))
    for flag in ADVISORY_HEALTH:
        if report.health.get(flag) is not True:
            findings.append(Finding("warn", flag, "false (not needed for a local ENU mission)"))


def _check_vehicle_state(report: VehicleReport, findings: list[Finding]) -> None:
    if report.armed is None:
        findings.append(Finding("fail", "armed", "armed state unknown (no heartbeat)"))
    elif report.armed:
        findings.append(
            Finding("fail", "armed", "the vehicle is already armed; fly-mission arms it itself")
        )
    if report.firmware is None:
        why = report.errors.get("firmware", "no AUTOPILOT_VERSION")
        findings.append(Finding("warn", "firmware", f"version unknown ({why})"))


def _check_offboard_params(report: VehicleReport, findings: list[Finding]) -> None:
    rcl = _num(report, "COM_RCL_EXCEPT", findings)
    if rcl is not None:
        bits = int(rcl)
        if not bits & RCL_EXCEPT_OFFBOARD_BIT:
            if report.rc_available:
                findings.append(
                    Finding(
                        "warn",
                        "COM_RCL_EXCEPT",
                        f"{bits}: Offboard bit (4) not set; losing RC will end offboard",
                    )
                )
            else:
                findings.append(
                    Finding(
                        "fail",
                        "COM_RCL_EXCEPT",
                        f"{bits}: Offboard bit (4) not set and no RC: PX4 refuses offboard "
                        f"without RC (set COM_RCL_EXCEPT to {bits | RCL_EXCEPT_OFFBOARD_BIT})",
                    )
                )
    loss = _num(report, "COM_OF_LOSS_T", findings)
    if loss is not None and not OF_LOSS_MIN_S <= loss <= OF_LOSS_MAX_S:
        findings.append(
            Finding(
                "fail",
                "COM_OF_LOSS_T",
                f"{loss:g} s outside [{OF_LOSS_MIN_S:g}, {OF_LOSS_MAX_S:g}] s "
                "(too short trips on jitter, too long flies blind after a companion failure)",
            )
        )


def _check_mission(report: VehicleReport, mission: Mission, findings: list[Finding]) -> None:
    from vosc_mission.envelope import Envelope, fit_mission, slowest_leg, unflyable

    speed = float(mission.vehicle.max_speed)
    limits = {name: _num(report, name, findings)
              for name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TILTMAX_AIR")}
    if any(v is None for v in limits.values()):
        return  # an unreadable limit already fails
    env = Envelope.from_params(limits)
    fitted, notes = fit_mission(mission, env)
    for param, note in notes:
        findings.append(Finding("info", param, note))
    slow = slowest_leg(mission, env)
    why = unflyable(mission, env, MIN_CRUISE)
    if why is not None and slow is not None:
        findings.append(Finding("fail", slow.param, why))
    for name, what, limit in (("MPC_XY_VEL_MAX", "horizontal", env.horizontal_speed),
                              ("MPC_Z_VEL_MAX_UP", "climb", env.up_speed),
                              ("MPC_Z_VEL_MAX_DN", "descent", env.down_speed)):
        if speed > limit + SPEED_TOLERANCE:
            findings.append(Finding(
                "info", name, f"avoidance velocities faster than {limit:g} m/s {what} are "
                f"slowed, direction kept (mission max_speed {speed:g} m/s)"))
    acc_hor = report.params.get("MPC_ACC_HOR")
    if acc_hor is None:
        findings.append(Finding("warn", "MPC_ACC_HOR", "could not read the parameter "
                                f"({report.errors.get('MPC_ACC_HOR', 'not reported')}); "
                                "it does not bound offboard flight"))
    elif math.isfinite(float(acc_hor)) and mission.vehicle.max_accel > float(acc_hor):
        findings.append(Finding(
            "info", "MPC_ACC_HOR", f"{float(acc_hor):g} m/s^2 shapes PX4's own modes; in offboard "
            f"the avoidance uses up to {fitted.vehicle.max_accel:.3g} m/s^2 (mission max_accel, "
            "within the tilt limit)"))
    loss = report.params.get("COM_OF_LOSS_T")
    if loss is not None and math.isfinite(float(loss)) and float(loss) > 0:
        blind = speed * float(loss)
        findings.append(
            Finding(
                "warn" if blind > 2.0 * mission.vehicle.body_radius else "info",
                "COM_OF_LOSS_T",
                f"after a companion failure the vehicle flies up to {blind:.1f} m "
                f"({speed:g} m/s x {float(loss):g} s) on its last setpoint before PX4 acts",
            )
        )


@dataclass(frozen=True)
class FailsafeActions:
    """What PX4 will do when the companion dies or the ground link drops (None = unread)."""

    offboard_loss: str | None  # e.g. "Return (COM_OBL_RC_ACT 0: Position mode needs RC)"
    offboard_loss_returns: bool  # the offboard-loss action ends in Return
    offboard_loss_after_s: float | None  # COM_OF_LOSS_T
    link_loss: str | None  # NAV_DLL_ACT
    link_loss_returns: bool
    link_loss_after_s: float | None  # COM_DL_LOSS_T
    return_alt_m: float | None  # RTL_RETURN_ALT
    descend_alt_m: float | None  # RTL_DESCEND_ALT


def _int_param(report: VehicleReport, name: str) -> int | None:
    value = report.params.get(name)
    if value is None or not math.isfinite(float(value)):
        return None
    return int(value)


def _float_param(report: VehicleReport, name: str) -> float | None:
    value = report.params.get(name)
    if value is None or not math.isfinite(float(value)):
        return None
    return float(value)


def failsafe_actions(report: VehicleReport) -> FailsafeActions:
    """PX4's reactions to offboard loss and ground link loss, from the parameters."""
    obl = _int_param(report, "COM_OBL_RC_ACT")
    obl_text, obl_rtl = None, False
    if obl is not None:
        name = OBL_ACTIONS.get(obl, f"unknown ({obl})")
        if obl in OBL_NEEDS_RC and not report.rc_available:
            obl_text, obl_rtl = f"Return (COM_OBL_RC_ACT {obl}: {name} needs RC)", True
        else:
            obl_text, obl_rtl = f"{name} (COM_OBL_RC_ACT {obl})", obl == 3
    dll = _int_param(report, "NAV_DLL_ACT")
    dll_text = None if dll is None else (
        f"{NAV_DLL_ACTIONS.get(dll, f'unknown ({dll})')} (NAV_DLL_ACT {dll})")
    return FailsafeActions(
        offboard_loss=obl_text, offboard_loss_returns=obl_rtl,
        offboard_loss_after_s=_float_param(report, "COM_OF_LOSS_T"),
        link_loss=dll_text, link_loss_returns=dll == 2,
        link_loss_after_s=_float_param(report, "COM_DL_LOSS_T"),
        return_alt_m=_float_param(report, "RTL_RETURN_ALT"),
        descend_alt_m=_float_param(report, "RTL_DESCEND_ALT"))


def _return_path(fs: FailsafeActions) -> str:
    alt = "RTL_RETURN_ALT unknown" if fs.return_alt_m is None else (
        f"climbs to {fs.return_alt_m:g} m above home (RTL_RETURN_ALT)")
    return f"Return {alt}, then flies a straight line home through whatever is in the way"


def _check_failsafes(report: VehicleReport, mission: Mission | None,
                     findings: list[Finding]) -> None:
    for name in FAILSAFE_PARAMS:
        if report.params.get(name) is None:
            why = report.errors.get(name, "not reported")
            findings.append(Finding("warn", name, f"could not read the parameter ({why}); "
                                    "what PX4 does on a companion or link loss is unknown"))
    fs = failsafe_actions(report)
    obstacles = mission is not None and mission.obstacle_count > 0
    after = "" if fs.offboard_loss_after_s is None else f" {fs.offboard_loss_after_s:g} s"
    obl = _int_param(report, "COM_OBL_RC_ACT")
    def said(param: str, text: str, falls: bool, returns: bool, fix: str) -> Finding:
        if falls:
            return Finding("warn", param, f"{text}: the vehicle falls; {fix}")
        if returns and obstacles:
            return Finding("warn", param, f"{text}: {_return_path(fs)} "
                           f"(this mission has obstacles); {fix}")
        return Finding("info", param, text)

    if fs.offboard_loss is not None:
        text = f"if the companion dies, PX4 flies {fs.offboard_loss} after{after} without setpoints"
        findings.append(said("COM_OBL_RC_ACT", text, obl in (6, 7), fs.offboard_loss_returns,
                             OBL_FIX))
    if fs.link_loss is not None:
        after = "" if fs.link_loss_after_s is None else f" after {fs.link_loss_after_s:g} s"
        dll = _int_param(report, "NAV_DLL_ACT")
        text = (f"if the ground link drops, PX4 does {fs.link_loss}{after}" if dll != 0 else
                "if the ground link drops, PX4 does nothing (NAV_DLL_ACT 0); offboard flies "
                "on while setpoints arrive")
        findings.append(said("NAV_DLL_ACT", text, dll in (5, 6), fs.link_loss_returns, DLL_FIX))


def assess(report: VehicleReport, mission: Mission | None = None) -> PreflightResult:
    """Every finding about the vehicle (and the mission if given); see the module doc."""
    findings: list[Finding] = []
    _check_health(report, findings)
    _check_vehicle_state(report, findings)
    _check_offboard_params(report, findings)
    _check_failsafes(report, mission, findings)
    if mission is not None:
        _check_mission(report, mission, findings)
    else:
        for name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR",
                     "MPC_TILTMAX_AIR"):
            if report.params.get(name) is None:
                why = report.errors.get(name, "not reported")
                findings.append(Finding("warn", name, f"could not read the parameter ({why})"))
    return PreflightResult(tuple(findings))


def format_report(report: VehicleReport, result: PreflightResult) -> str:
    """Human-readable text of a check (the CLI prints it)."""
    lines = [f"firmware: {report.firmware or 'unknown'}"]
    lines.append(f"flight mode: {report.flight_mode or 'unknown'}")
    armed = "unknown" if report.armed is None else ("yes" if report.armed else "no")
    lines.append(f"armed: {armed}")
    rc = "unknown" if report.rc_available is None else ("yes" if report.rc_available else "no")
    lines.append(f"rc available: {rc}")
    lines.append("health:")
    for flag in REQUIRED_HEALTH + ADVISORY_HEALTH:
        value = report.health.get(flag)
        lines.append(f"  {flag}: {'unknown' if value is None else str(value).lower()}")
    lines.append("params:")
    for name, meaning in PARAMS.items():
        value = report.params.get(name)
        shown = report.errors.get(name, "unknown") if value is None else f"{value:g}"
        lines.append(f"  {name} = {shown}  ({meaning})")
    for f in result.findings:
        lines.append(str(f))
    lines.append("READY" if result.ready else f"NOT READY ({len(result.reasons)} reasons)")
    return "\n".join(lines)
