"""The mission as PX4 will fly it: per-axis speed and acceleration limits from PX4's
parameters, the cruise speed that stays inside them, and a ground start lifted to the
takeoff height. Pure: no I/O (the service and `vosc check` read the parameters).

In offboard PX4 bounds the velocity setpoint per axis (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP,
MPC_Z_VEL_MAX_DN: PX4's mc_pos_control sets them as the controller's velocity limits in
offboard), while the planner plans in a sphere of radius vehicle.max_speed. The horizontal
acceleration in offboard is bounded by the tilt limit MPC_TILTMAX_AIR (g tan(tilt)), not by
MPC_ACC_HOR, which shapes PX4's own position and mission modes only; it is read and
reported (`vosc check`), not planned with. A command outside PX4's box is clipped per axis,
which turns it: an avoidance velocity proven clear would fly another direction. So:
- the cruise along the route is lowered until every leg's velocity is inside the box
  (`fit_mission`), so tracking never meets PX4's clip;
- every command is scaled (direction kept) into the box before it is sent (`into_box`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from vosc_mission.mission import Mission

# PX4 parameters read at connect, and what each one bounds.
PX4_LIMIT_PARAMS: dict[str, str] = {
    "MPC_XY_VEL_MAX": "horizontal speed, m/s",
    "MPC_Z_VEL_MAX_UP": "climb rate, m/s",
    "MPC_Z_VEL_MAX_DN": "descent rate, m/s",
    "MPC_TILTMAX_AIR": "tilt limit in flight, deg (bounds offboard acceleration)",
    "MPC_ACC_HOR": "horizontal acceleration of PX4's own modes, m/s^2 (not offboard)",
}
GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class Envelope:
    """Per-axis bounds the vehicle will really fly (ENU; m/s, m/s^2); inf = unbounded."""

    horizontal_speed: float = math.inf
    up_speed: float = math.inf
    down_speed: float = math.inf
    horizontal_accel: float = math.inf  # from the tilt limit
    sources: tuple[tuple[str, str], ...] = ()  # (bound name, PX4 parameter that set it)

    @staticmethod
    def from_params(params: dict[str, float | None]) -> Envelope:
        """Bounds from the PX4 parameters that could be read (missing ones: unbounded)."""
        def val(name: str) -> float:
            v = params.get(name)
            return float(v) if v is not None and math.isfinite(float(v)) and v > 0 else math.inf

        names = {"horizontal_speed": "MPC_XY_VEL_MAX", "up_speed": "MPC_Z_VEL_MAX_UP",
                 "down_speed": "MPC_Z_VEL_MAX_DN", "horizontal_accel": "MPC_TILTMAX_AIR"}
        values = {k: val(p) for k, p in names.items()}
        tilt = values["horizontal_accel"]
        values["horizontal_accel"] = (GRAVITY * math.tan(math.radians(tilt))
                                      if tilt < 89.0 else math.inf)
        return Envelope(**values, sources=tuple((k, p) for k, p in names.items()
                                                if math.isfinite(values[k])))

    def source(self, bound: str) -> str:
        return dict(self.sources).get(bound, bound)


def into_box(v: np.ndarray, env: Envelope) -> np.ndarray:
    """v (ENU, m/s) scaled down, direction kept, until every per-axis bound holds."""
    v = np.asarray(v, float)
    scale = 1.0
    h = math.hypot(float(v[0]), float(v[1]))
    if h > env.horizontal_speed:
        scale = min(scale, env.horizontal_speed / h)
    if v[2] > env.up_speed:
        scale = min(scale, env.up_speed / float(v[2]))
    elif -v[2] > env.down_speed:
        scale = min(scale, env.down_speed / float(-v[2]))
    return v * scale if scale < 1.0 else v


def box_speed(direction: np.ndarray, env: Envelope, max_speed: float) -> float:
    """The largest speed (m/s) along `direction` inside the sphere and the box."""
    d = np.asarray(direction, float)
    n = float(np.linalg.norm(d))
    if n == 0.0:
        return max_speed
    return float(np.linalg.norm(into_box(d * (max_speed / n), env)))


def _binding(direction: np.ndarray, env: Envelope, speed: float) -> str:
    """Which speed bound limits a velocity `speed` (m/s) along `direction` most."""
    d = np.asarray(direction, float) / float(np.linalg.norm(direction))
    ratios = {"horizontal_speed": env.horizontal_speed / max(math.hypot(d[0], d[1]) * speed, 1e-12),
              "up_speed": env.up_speed / max(d[2] * speed, 1e-12),
              "down_speed": env.down_speed / max(-d[2] * speed, 1e-12)}
    return min(ratios, key=ratios.__getitem__)


BOUND_WORDS = {"horizontal_speed": "horizontal speed", "up_speed": "climb",
               "down_speed": "descent", "horizontal_accel": "acceleration"}


@dataclass(frozen=True)
class SlowLeg:
    """The leg of a route PX4's limits leave slowest, and the limit that does it."""

    leg: int  # 1-based: leg k runs from waypoint k-1 to waypoint k
    speed: float  # m/s, the fastest PX4 will fly along it
    param: str  # the PX4 parameter that binds (or the bound's name if none set it)
    value: float  # that parameter's value


def slowest_leg(mission: Mission, env: Envelope) -> SlowLeg | None:
    """The leg along which PX4's box and the mission's cruise leave the least speed;
    None for a route without a leg of non-zero length."""
    cruise = mission.planner.cruise_speed or mission.vehicle.max_speed
    worst: SlowLeg | None = None
    for k, leg in enumerate(np.diff(np.asarray(mission.route, float), axis=0), start=1):
        if float(np.linalg.norm(leg)) == 0.0:
            continue
        along = box_speed(leg, env, cruise)
        if worst is None or along < worst.speed:
            bound = _binding(leg, env, cruise)
            worst = SlowLeg(k, along, env.source(bound), float(getattr(env, bound)))
    return worst


def unflyable(mission: Mission, env: Envelope, min_speed: float) -> str | None:
    """One line naming the fix when PX4's limits leave some leg slower than min_speed
    (m/s), else None."""
    slow = slowest_leg(mission, env)
    cruise = mission.planner.cruise_speed or mission.vehicle.max_speed
    if slow is None or slow.speed >= min_speed or slow.speed >= cruise - 1e-9:
        return None  # fast enough, or slow by the mission's own choice, not PX4's
    fix = "raise it or flatten the route" if slow.param.startswith("MPC_Z_") else "raise it"
    return (f"mission {mission.source}: PX4's limits leave {slow.speed:.2f} m/s along leg "
            f"{slow.leg} ({slow.param} {slow.value:g}, under {min_speed:g} m/s): {fix}")


def lift_ground_start(mission: Mission, takeoff_m: float) -> Mission:
    """A route whose first waypoint lies below `takeoff_m` (m, above the local origin)
    starts at the takeoff height instead: PX4's takeoff flies that part, and a route that
    pulls the vehicle back to the ground makes PX4's land detector ignore it."""
    route = np.array(mission.route, float)
    if route[0, 2] >= takeoff_m:
        return mission
    route[0, 2] = takeoff_m
    route.setflags(write=False)
    return dataclasses.replace(mission, route=route)


def fit_mission(mission: Mission, env: Envelope) -> tuple[Mission, list[tuple[str, str]]]:
    """(the mission with a cruise speed and acceleration PX4 will fly, a note per change as
    (PX4 parameter, one line)).

    Cruise: the smallest over the legs of the largest speed along the leg inside the box.
    Acceleration: vehicle.max_accel, at most the horizontal acceleration bound (the
    planner's acceleration is a norm bound). Box: the vehicle's max_climb, max_descent and
    max_horizontal are PX4's speed bounds, in which the planner tests every velocity.
    """
    notes: list[tuple[str, str]] = []
    lim = mission.vehicle
    cruise = mission.planner.cruise_speed or lim.max_speed
    fitted = cruise
    for k, leg in enumerate(np.diff(np.asarray(mission.route, float), axis=0), start=1):
        if float(np.linalg.norm(leg)) == 0.0:
            continue
        along = box_speed(leg, env, cruise)
        if along < fitted - 1e-9:
            fitted = along
            bound = _binding(leg, env, cruise)
            notes.append((env.source(bound),
                          f"{BOUND_WORDS[bound]} capped at {getattr(env, bound):g} m/s by "
                          f"{env.source(bound)}: cruise along leg {k} lowered from {cruise:g} "
                          f"to {along:.2f} m/s"))
    accel = min(lim.max_accel, env.horizontal_accel)
    if accel < lim.max_accel:
        notes.append((env.source("horizontal_accel"),
                      f"acceleration capped at {accel:.3g} m/s^2 by "
                      f"{env.source('horizontal_accel')} (mission: {lim.max_accel:g})"))
    box = {"max_climb": env.up_speed, "max_descent": env.down_speed,
           "max_horizontal": env.horizontal_speed}
    same_box = all(getattr(lim, k) == x for k, x in box.items())
    if fitted == cruise and accel == lim.max_accel and same_box:
        return mission, notes
    planner = (mission.planner if fitted == cruise
               else dataclasses.replace(mission.planner, cruise_speed=round(fitted, 6)))
    # the planner tests every velocity in PX4's box, as PX4 will fly it
    vehicle = dataclasses.replace(lim, max_accel=accel, **box)
    return dataclasses.replace(mission, planner=planner, vehicle=vehicle), notes
