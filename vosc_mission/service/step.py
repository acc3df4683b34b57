"""One setpoint step: the planner's decision -> the setpoint that goes to the vehicle.

The service's deadline loop and the simulator both call `compute_setpoint`, so what
`vosc simulate` flies is what `vosc fly-mission` sends (ENU, m/s, m/s^2, s):
- a failed or non-finite decision, a decision slower than the period, or a brake asked
  by the caller (stale telemetry, a degraded track feed) sends zero velocity; too many
  in a row end the mission (`Setpoint.fatal`);
- otherwise the planner's velocity clamped to max_speed, scaled into PX4's per-axis box
  (envelope.into_box), straight up while the vehicle is still on the ground
  (safety.liftoff), and rate-limited to max_accel against the last sent command; a
  vertical part grows only as the flown horizontal speed leaves room under max_speed
  (safety.vertical_after_horizontal: PX4 flies vertical changes first);
- the geofence limits the speed towards each wall so the body stays inside, and at the
  floor FLOOR_MARGIN_M higher, climbing back when under it (a breach of the fence by more
  than 1 m is fatal); a downward range sensor's height, when given, holds floor and
  ceiling instead of the estimate's (core.rangefloor);
- the acceleration feed-forward (core.feedforward) goes with it when asked for.

Pure: the decision, the times and the state are arguments; the next state comes back in
the setpoint and is carried on only once the setpoint is sent (`Setpoint.state`), so a
setpoint recomputed before its slot does not count twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vosc_mission.core.feedforward import FeedforwardParams, FeedforwardState, feedforward_step
from vosc_mission.core.types import Obstacles, PlanDecision, Planner
from vosc_mission.envelope import Envelope, into_box
from vosc_mission.service import safety

MAX_PLANNER_FAILURES = 25  # consecutive planner errors before giving up (Hold)
MAX_LATE_DECISIONS = 50  # consecutive decisions slower than the period before giving up (Hold)
GEOFENCE_BREACH_M = 1.0  # m outside the geofence that ends the mission
# m kept between the body and the geofence's floor, beyond the body radius: PX4's height
# estimate wanders from the truth (0.25 m std dev on SIH, correlated over seconds; 0.4-0.6 m
# seen within a flight). On PX4 SITL, with the centre allowed down to the fence's floor,
# the indoor room's vehicle sat on the floor by SIH's truth, stuck, and was hit by an
# obstacle; with 0.3 m it still touched the floor in 3 of 6 flights.
FLOOR_MARGIN_M = 0.5
# Below the kept floor (by a range sensor's height: PX4's estimate can drift 1 m from it
# while its velocity loop holds the estimate's vertical speed) the vehicle climbs back at
# FLOOR_RETURN_GAIN per metre under it, at most FLOOR_RETURN_MPS: a zero vertical command
# alone let it sink 0.5 m below the kept floor on PX4 SITL.
FLOOR_RETURN_GAIN = 1.0  # 1/s
FLOOR_RETURN_MPS = 0.5  # m/s


@dataclass(frozen=True)
class StepLimits:
    """What shapes every setpoint. period (s): a decision slower than this is late (None:
    never late, as in the lock-step simulation); a late one is still flown when it took no
    longer than `late_flown` s (the command latency the planner's cones already allow
    for: avoid.latency), slower ones brake; feedforward: None sends no acceleration."""

    max_speed: float  # m/s
    max_accel: float  # m/s^2
    envelope: Envelope = field(default_factory=Envelope)
    geofence: tuple[np.ndarray, np.ndarray] | None = None  # (lower, upper) ENU m
    period: float | None = None
    feedforward: FeedforwardParams | None = None
    late_flown: float = 0.0  # s
    keep_in: tuple[np.ndarray, np.ndarray] | None = None  # the box the centre is kept in


def step_limits(mission: Any, envelope: Envelope | None = None, period: float | None = None,
                feedforward: bool = False) -> StepLimits:
    """The limits of `mission` (vehicle limits, geofence) as the service and the
    simulator both build them; envelope: PX4's box (None: unbounded)."""
    lim = mission.vehicle
    ff = (FeedforwardParams(max_accel=lim.max_accel, speed_limit=lim.max_speed)
          if feedforward else None)
    return StepLimits(lim.max_speed, lim.max_accel, envelope or Envelope(), mission.geofence,
                      period, ff, late_flown=float(mission.planner.avoid.latency),
                      keep_in=keep_in_box(mission.geofence, lim.body_radius))


def keep_in_box(geofence: tuple[np.ndarray, np.ndarray] | None,
                body_radius: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The box (ENU m) the vehicle's centre is kept in: the geofence less the body radius
    on every side and FLOOR_MARGIN_M more above its floor; an axis too short for that
    keeps its middle."""
    if geofence is None:
        return None
    lower, upper = (np.asarray(b, float) for b in geofence)
    lo = lower + body_radius + np.array([0.0, 0.0, FLOOR_MARGIN_M])
    hi = upper - body_radius
    mid = 0.5 * (lower + upper)
    return np.where(lo <= hi, lo, mid), np.where(lo <= hi, hi, mid)


@dataclass(frozen=True)
class StepState:
    """Carried from one sent setpoint to the next."""

    command: np.ndarray = field(default_factory=lambda: np.zeros(3))  # last sent, m/s
    failures: int = 0  # planner errors in a row
    late: int = 0  # late decisions in a row
    feedforward: FeedforwardState = field(default_factory=FeedforwardState)


@dataclass(frozen=True)
class PlanOutcome:
    """One planner call: its decision (None when it failed), wall-clock time (s), error."""

    decision: PlanDecision | None
    plan_s: float
    error: str | None = None


def plan_once(planner: Planner, t: float, position: np.ndarray, velocity: np.ndarray,
              obstacles: Obstacles, clock: Callable[[], float]) -> PlanOutcome:
    """Call the planner, timed with `clock` (s); an exception or a non-finite velocity
    is a failed decision, not a crash."""
    start = clock()
    try:
        decision = planner.plan(t, position, velocity, obstacles)
        v = np.asarray(decision.velocity, dtype=float).reshape(3)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"non-finite velocity {v}")
    except Exception as exc:  # noqa: BLE001 - any planner failure brakes
        return PlanOutcome(None, clock() - start, f"{exc.__class__.__name__}: {exc}")
    return PlanOutcome(decision, clock() - start)


@dataclass(frozen=True)
class Setpoint:
    """What goes out: command (ENU m/s), acceleration feed-forward (ENU m/s^2, None
    without), the mode flown and why it is a brake (None when it is not)."""

    command: np.ndarray
    acceleration: np.ndarray | None
    mode: str
    reason: str | None
    planner_velocity: np.ndarray  # the planner's own velocity (zeros without a decision)
    decision: PlanDecision | None  # the planner's decision (also when it came late)
    plan_s: float
    clipped: bool  # the planner asked for more than max_speed
    state: StepState  # to carry on once this setpoint is sent
    events: tuple[tuple[str, dict[str, Any]], ...] = ()  # (name, fields) to count and log
    fatal: str | None = None  # the mission cannot go on: why
    fatal_kind: str | None = None  # "planner" | "late" | "geofence"

    @property
    def brake(self) -> bool:
        return self.reason is not None


def compute_setpoint(state: StepState, limits: StepLimits, *, position: np.ndarray,
                     velocity: np.ndarray, in_air: bool, outcome: PlanOutcome | None,
                     dt: float, send_dt: float, brake: str | None = None,
                     fence_position: np.ndarray | None = None) -> Setpoint:
    """The setpoint for one step (see the module doc).

    outcome: the planner's call, None when `brake` (a mode name such as "brake_stale")
    is set and the planner was not asked. dt (s): the time from the last sent setpoint
    to this one's slot, for the acceleration limit; send_dt (s): the same for the
    feed-forward's rate term. fence_position (ENU m): where the keep-in box is held, when
    a downward range sensor knows the height better than the estimate (None: position).
    """
    failures, late = state.failures, state.late
    events: list[tuple[str, dict[str, Any]]] = []
    fatal = kind = None
    decision = None
    plan_s = 0.0
    mode = brake or "brake"
    if brake is None:
        assert outcome is not None
        plan_s = outcome.plan_s
        decision = outcome.decision
        if decision is None:
            failures += 1
            events.append(("planner_error", {"error": outcome.error}))
            brake = "brake_planner_error"
            if failures >= MAX_PLANNER_FAILURES:
                fatal, kind = f"planner keeps failing: {outcome.error}", "planner"
        else:
            failures = 0
            if limits.period is not None and plan_s > limits.period:
                # a decision a little late is still the newest answer, and the cones allow
                # for that much delay: braking to zero instead would throw the vehicle off
                # the plan it was proven safe on (a late replan on PX4 SITL did, and the
                # vehicle lost 1.2 m/s beside the obstacle it was passing)
                flown = plan_s <= limits.late_flown
                if not flown:
                    brake = "brake_late"  # the decision stays: its threats and goal count
                events.append(("late_decision", {"plan_ms": round(plan_s * 1e3, 2),
                                                 "flown": flown}))
                late += 1
                if late >= MAX_LATE_DECISIONS:
                    fatal, kind = (f"planner too slow: {late} decisions in a row over the "
                                   f"{limits.period * 1e3:.0f} ms period "
                                   f"(last {plan_s * 1e3:.0f} ms)"), "late"
            else:
                late = 0
        mode = brake or decision.mode
    planner_v = (np.asarray(decision.velocity, float).reshape(3) if decision is not None
                 else np.zeros(3))
    clipped = False
    if brake is not None:
        cmd = np.zeros(3)
    else:
        clipped = float(np.linalg.norm(planner_v)) > limits.max_speed
        cmd = into_box(safety.clamp_speed(planner_v, limits.max_speed), limits.envelope)
        if not in_air:  # a route starting on the ground: lift off first
            cmd = safety.liftoff(cmd, limits.max_speed)
        cmd = safety.clamp_accel(cmd, state.command, dt, limits.max_accel)
        cmd = safety.vertical_after_horizontal(cmd, velocity, limits.max_speed)
    if limits.geofence is not None and fatal is None:
        lower, upper = limits.geofence
        out = safety.outside_by(position, lower, upper)
        if out > GEOFENCE_BREACH_M:
            fatal, kind = f"geofence breached by {out:.1f} m", "geofence"
        lower, upper = limits.keep_in or limits.geofence
        held = position if fence_position is None else fence_position
        cmd = safety.clamp_geofence(cmd, held, lower, upper, limits.max_accel, velocity)
        under = float(lower[2] - held[2])
        if under > 0.0 and brake is None:  # under the kept floor: back up to it
            cmd = cmd.copy()
            cmd[2] = max(cmd[2], min(FLOOR_RETURN_GAIN * under, FLOOR_RETURN_MPS,
                                     limits.max_speed))
            room = math.sqrt(max(limits.max_speed ** 2 - cmd[2] ** 2, 0.0))
            horizontal = math.hypot(cmd[0], cmd[1])
            if horizontal > room:  # the horizontal gives way, within max_speed
                cmd[:2] *= room / horizontal
    acc = None
    ff = state.feedforward
    if limits.feedforward is not None:
        acc, ff = feedforward_step(limits.feedforward, ff, cmd, velocity,
                                   send_dt if math.isfinite(send_dt) else dt)
    return Setpoint(cmd, acc, mode, brake, planner_v, decision, plan_s, clipped,
                    StepState(cmd, failures, late, ff), tuple(events), fatal, kind)
