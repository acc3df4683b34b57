"""Lock-step simulation of one mission with one planner, faster than real time.

Each step of dt = 1/rate_hz s: the obstacles' true states come from mission.world(seed)
at mission time t; the vehicle senses those whose centre is within vehicle.sensing_range
(optionally with Gaussian position noise and the matching covariance); the planner decides
a velocity command (its wall-clock decision time is measured); the service's setpoint step
(service.step.compute_setpoint: a failed decision brakes, speed clamp, acceleration limit
against the last command, geofence; no PX4 box, never late: lock step) shapes it as
`vosc fly-mission` would send it; the point-mass plant (core.plant.point_mass_step,
mission max_accel, lag PLANT_LAG_S) tracks that setpoint.

The run stops when the goal is reached (the planner says so, or the route monitor
core.route.RouteMonitor, which follows the vehicle's progress along the route, saw every
waypoint passed or missed in order and then the vehicle within the goal's acceptance
radius: being near the last waypoint before the route is flown does not count) or at the
time budget
TIMEOUT_FACTOR x (route length / cruise speed) + TIMEOUT_EXTRA_S. Contact and clearance are
judged between samples too (sim.metrics.clearance). Frame ENU, units m, s.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vosc_mission.core.plant import point_mass_step
from vosc_mission.core.route import RouteMonitor
from vosc_mission.core.types import Obstacles, Planner
from vosc_mission.core.world import World
from vosc_mission.mcaplog import write_simulation
from vosc_mission.mission import Mission
from vosc_mission.planners import make_planner
from vosc_mission.service.step import StepState, compute_setpoint, plan_once, step_limits
from vosc_mission.sim import metrics
from vosc_mission.viz.recorder import simulation_scene

PLANT_LAG_S = 0.1  # s, first-order lag of the velocity tracking (a short autopilot lag)
TIMEOUT_FACTOR = 3.0  # x the time to fly the route's legs at cruise speed
TIMEOUT_EXTRA_S = 30.0  # s, added to the budget (slack for short routes and long detours)
PROGRESS_EVERY_S = 1.0  # s of simulated time between progress callbacks

TRAJECTORY_HEADER = (
    "t,x,y,z,vx,vy,vz,cmd_vx,cmd_vy,cmd_vz,mode,threats,replanned,sensed,plan_ms"
)
OBSTACLES_HEADER = "t,id,x,y,z,radius"


class SimulationError(RuntimeError):
    """The simulation could not continue (e.g. a planner returned a non-finite command)."""


@dataclass(frozen=True)
class SimSummary:
    """Outcome of one run; the fields of summary.json."""

    success: bool  # reached the goal with no contact
    reached_goal: bool
    contact: bool  # clearance < 0 at some instant, between samples included
    min_clearance_m: float | None  # centre distance - both radii; None: no obstacle
    path_length_m: float
    flight_time_s: float  # time at the end of the run (goal or time-out)
    max_speed_mps: float
    max_accel_mps2: float
    jerk_rms: float  # m/s^3, from second differences of the velocity at rate_hz
    replans: int  # steps where the planner made a new local trajectory
    plan_ms_p50: float  # planner decision time (wall clock), median, ms
    plan_ms_p99: float
    planner: str
    seed: int | None
    mission: str
    steps: int  # rows of trajectory.csv
    end_reason: str  # goal | timeout | planner_done (planner stopped off the goal) | geofence
    contact_t_s: float | None
    contact_id: str | None  # obstacle of the first contact
    min_clearance_t_s: float | None
    min_clearance_id: str | None
    final_distance_m: float  # to the goal, at the end
    plan_ms_max: float
    cmd_clipped: int  # planner commands above max_speed that the setpoint step clipped
    obstacles: int
    rate_hz: float
    time_budget_s: float
    geofence_violation_m: float | None  # farthest centre excursion outside the geofence
    waypoints: tuple[dict, ...] = ()  # per waypoint, in order: status, t_s, closest_m
    min_avoid_speed_mps: float | None = None  # slowest while avoiding, once at cruise
    #                                         (metrics.min_speed_avoiding); None: never
    accel_energy: float = 0.0  # m^2/s^3, integral of |a|^2 (metrics.accel_energy)

    def to_dict(self) -> dict:
        return asdict(self)


def route_length(route: np.ndarray) -> float:
    """Length (m) of the polyline through the route's waypoints."""
    return metrics.path_length(np.asarray(route, float))


def cruise_speed(mission: Mission) -> float:
    """The mission's cruise speed (m/s): planner.cruise_speed, else vehicle.max_speed."""
    return float(mission.planner.cruise_speed or mission.vehicle.max_speed)


def time_budget(mission: Mission) -> float:
    """Time-out (s): TIMEOUT_FACTOR x route length / cruise speed + TIMEOUT_EXTRA_S."""
    return TIMEOUT_FACTOR * route_length(mission.route) / cruise_speed(mission) + TIMEOUT_EXTRA_S


def sense(
    truth: Obstacles, position: np.ndarray, sensing_range: float, noise: float,
    rng: np.random.Generator,
) -> Obstacles:
    """Obstacles within range (true centre distance); Gaussian position noise if noise > 0."""
    seen = truth.within(position, sensing_range)
    if noise <= 0.0 or len(seen) == 0:
        return seen
    n = len(seen)
    noisy = seen.position + rng.normal(0.0, noise, size=(n, 3))
    cov = np.broadcast_to(np.eye(3) * noise**2, (n, 3, 3)).copy()
    return Obstacles(seen.ids, noisy, seen.velocity, seen.radius, cov)


def resolve_seed(mission: Mission, seed: int | None) -> int | None:
    if seed is not None:
        return int(seed)
    if mission.random_obstacles is not None:
        return int(mission.random_obstacles.seed)
    return None


def run_simulation(
    mission: Mission,
    planner: str | Planner = "vosc",
    out_dir: Path | None = None,
    seed: int | None = None,
    rate_hz: float = 50.0,
    progress: Callable[[float], None] | None = None,
    world: World | None = None,
    mcap: bool = True,
) -> SimSummary:
    """Fly `mission` with `planner` (a registry name or a Planner object) in lock step.

    seed overrides random_obstacles.seed and seeds the perception noise; world overrides
    mission.world(seed) (tests, custom scenarios). progress(fraction of the time budget)
    is called about once per simulated second and with 1.0 at the end. Writes
    trajectory.csv, obstacles.csv and summary.json into out_dir when given, and flight.mcap
    unless mcap is False (it costs ~0.1 ms per step and obstacle-step: 0.15-0.2 s for a
    run of the paper's experiments; the benchmark's hundreds of runs skip it).
    """
    if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive number (got {rate_hz!r})")
    dt = 1.0 / rate_hz
    used_seed = resolve_seed(mission, seed)
    if world is None:
        world = mission.world(used_seed)
    plan_obj = make_planner(planner, mission) if isinstance(planner, str) else planner
    planner_name = planner if isinstance(planner, str) else str(getattr(planner, "name", "custom"))
    rng = np.random.default_rng([0 if used_seed is None else used_seed, 7919])

    limits = mission.vehicle
    goal = np.asarray(mission.route[-1], float)
    monitor = RouteMonitor(mission.route, limits, mission.planner, mission.waypoints)
    noise = float(mission.perception.position_noise)
    budget = time_budget(mission)
    max_steps = int(math.ceil(budget * rate_hz)) + 1
    n_obs = len(world)
    shaping = step_limits(mission)  # the service's setpoint step, lock step: never late
    state = StepState()

    t_log = np.zeros(max_steps)
    pos_log = np.zeros((max_steps, 3))
    vel_log = np.zeros((max_steps, 3))
    cmd_log = np.zeros((max_steps, 3))
    obs_log = np.zeros((max_steps, n_obs, 3))
    obs_vel_log = np.zeros((max_steps, n_obs, 3))
    threats = np.zeros(max_steps, int)
    replanned = np.zeros(max_steps, bool)
    sensed_n = np.zeros(max_steps, int)
    plan_s = np.zeros(max_steps)
    modes: list[str] = []

    p = np.asarray(mission.route[0], float).copy()
    v = np.zeros(3)
    end_reason = "timeout"
    clipped = 0
    next_progress = PROGRESS_EVERY_S
    scene = simulation_scene(mission, keep=out_dir is not None and mcap)  # viz: scene, live view
    k = 0
    while True:
        t = k * dt
        truth = world.at(t)
        sensed = sense(truth, p, limits.sensing_range, noise, rng)
        outcome = plan_once(plan_obj, t, p.copy(), v.copy(), sensed, time.perf_counter)
        sp = compute_setpoint(state, shaping, position=p, velocity=v, in_air=True,
                              outcome=outcome, dt=dt, send_dt=dt)
        if sp.fatal_kind == "planner":
            raise SimulationError(f"planner {planner_name!r}: {sp.fatal} at t = {t:.3f} s")
        state = sp.state
        decision = sp.decision
        plan_s[k] = outcome.plan_s
        cmd = sp.command
        clipped += sp.clipped
        t_log[k], pos_log[k], vel_log[k], cmd_log[k] = t, p, v, cmd
        obs_log[k], obs_vel_log[k] = truth.position, truth.velocity
        if decision is not None:
            threats[k], replanned[k] = decision.threats, decision.replanned
        sensed_n[k] = len(sensed)
        modes.append(sp.mode)
        if scene is not None and decision is not None:  # viz: the scene channels (and pace)
            scene.on_step(t, p, v, cmd, truth, sensed, plan_obj, decision, plan_s[k])
        k += 1
        monitor.update(t, p)
        if monitor.goal_reached:
            end_reason = "goal"
            break
        if decision is not None and decision.goal_reached:
            end_reason = "planner_done"
            break
        if sp.fatal is not None:  # the service would end the mission here (geofence)
            end_reason = sp.fatal_kind or "aborted"
            break
        if k >= max_steps:
            break
        p, v, _ = point_mass_step(p, v, cmd, dt, limits.max_accel, PLANT_LAG_S)
        if progress is not None and t + dt >= next_progress:
            next_progress += PROGRESS_EVERY_S
            progress(min((t + dt) / budget, 1.0))

    t_log, pos_log, vel_log, cmd_log = t_log[:k], pos_log[:k], vel_log[:k], cmd_log[:k]
    obs_log, obs_vel_log = obs_log[:k], obs_vel_log[:k]
    clear = metrics.clearance(t_log, pos_log, obs_log, world.radius, limits.body_radius)
    reached = monitor.goal_reached
    p50, p99, pmax = metrics.percentiles_ms(plan_s[:k])
    summary = SimSummary(
        success=reached and not clear.contact,
        reached_goal=reached,
        contact=clear.contact,
        min_clearance_m=clear.min_clearance_m,
        path_length_m=metrics.path_length(pos_log),
        flight_time_s=float(t_log[-1]),
        max_speed_mps=metrics.max_speed(vel_log),
        max_accel_mps2=metrics.max_accel(t_log, vel_log),
        jerk_rms=metrics.jerk_rms(t_log, vel_log),
        replans=int(replanned[:k].sum()),
        plan_ms_p50=p50,
        plan_ms_p99=p99,
        planner=planner_name,
        seed=used_seed,
        mission=mission.name,
        steps=k,
        end_reason=end_reason,
        contact_t_s=clear.contact_t_s,
        contact_id=None if clear.contact_index is None else world.ids[clear.contact_index],
        min_clearance_t_s=clear.min_clearance_t_s,
        min_clearance_id=(
            None if clear.min_clearance_index is None else world.ids[clear.min_clearance_index]
        ),
        final_distance_m=float(np.linalg.norm(pos_log[-1] - goal)),
        plan_ms_max=pmax,
        cmd_clipped=clipped,
        obstacles=n_obs,
        rate_hz=float(rate_hz),
        time_budget_s=budget,
        geofence_violation_m=(
            None if mission.geofence is None
            else metrics.box_violation(pos_log, mission.geofence[0], mission.geofence[1])
        ),
        waypoints=tuple(monitor.records()),
        min_avoid_speed_mps=metrics.min_speed_avoiding(vel_log, modes, cruise_speed(mission)),
        accel_energy=metrics.accel_energy(t_log, vel_log),
    )
    if out_dir is not None:
        write_run(
            Path(out_dir), summary, t_log, pos_log, vel_log, cmd_log, modes,
            threats[:k], replanned[:k], sensed_n[:k], plan_s[:k], world, obs_log,
            obs_vel_log if mcap else None, mcap=mcap,
            scene=scene.messages if scene is not None else (),  # viz: the scene channels
        )
    if progress is not None:
        progress(1.0)
    return summary


def write_run(
    out_dir: Path,
    summary: SimSummary,
    t: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    command: np.ndarray,
    modes: list[str],
    threats: np.ndarray,
    replanned: np.ndarray,
    sensed: np.ndarray,
    plan_s: np.ndarray,
    world: World,
    obs_position: np.ndarray,
    obs_velocity: np.ndarray | None = None,
    mcap: bool = True,
    scene: tuple | list = (),
) -> None:
    """Write trajectory.csv, obstacles.csv, summary.json and flight.mcap (the same as typed
    channels, mission-time clock: vosc_mission.mcaplog) into out_dir (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmt = "%.6f," * 10 + "%s,%d,%d,%d,%.4f"
    columns = [t, *position.T, *velocity.T, *command.T]
    rows = zip(
        *(c.tolist() for c in columns), modes, threats.tolist(), replanned.astype(int).tolist(),
        sensed.tolist(), (plan_s * 1e3).tolist(), strict=True,
    )
    body = "\n".join([fmt % r for r in rows])
    (out_dir / "trajectory.csv").write_text(TRAJECTORY_HEADER + "\n" + body + "\n")

    k, n = obs_position.shape[:2]
    with (out_dir / "obstacles.csv").open("w") as fh:
        fh.write(OBSTACLES_HEADER + "\n")
        if n:
            flat = obs_position.reshape(k * n, 3)
            rows = zip(
                np.repeat(t, n).tolist(), list(world.ids) * k, *flat.T.tolist(),
                np.tile(world.radius, k).tolist(), strict=True,
            )
            fh.write("\n".join(["%.6f,%s,%.6f,%.6f,%.6f,%.4f" % r for r in rows]) + "\n")
    (out_dir / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
    if not mcap:
        return
    write_simulation(
        out_dir / "flight.mcap", t, position, velocity, command, modes, threats, replanned,
        sensed, plan_s, tuple(world.ids), obs_position,
        np.zeros_like(obs_position) if obs_velocity is None else obs_velocity, world.radius,
        summary.to_dict(), scene,
    )
