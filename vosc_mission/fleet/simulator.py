"""Lock-step simulation of a fleet: every vehicle with its own planner, in one world.

Each step of dt = 1/rate_hz s, for every vehicle in turn (all from the same instant's
states): the obstacles' true states come from fleet.world(seed) at mission time t; the
vehicle senses the obstacles and its peers (position, velocity, body radius) whose centre
is within its sensing range, through the single-vehicle simulator's sensing model
(sim.simulator); for the VOSC planner the peers are cooperative obstacles
(fleet.reciprocity.cooperative_view: reciprocal velocity and the right-hand tie-break;
fleet.planner: no local replanning around a threatening peer),
for ORCA they are passed as they are (ORCA's own reciprocity takes half); the planner's
decision is shaped by the service's setpoint step (service.step, as in the single-vehicle
simulator: speed clamp, acceleration limit, geofence, brake on a failed decision) and drives
the same point-mass plant. Vehicles keep flying after their goal (they hold it, and still get out of the
way) until every one has reached its goal, stopped off it, or the time budget (the
longest of the vehicles' single-vehicle budgets) runs out. Contact and clearance are
judged between samples, against obstacles and peers, over the whole run.
Frame ENU, units m, s.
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
from vosc_mission.fleet.mission import FleetMission
from vosc_mission.fleet.planner import CooperativeVoscPlanner
from vosc_mission.fleet.reciprocity import TIE_SHIFT, concat, cooperative_view
from vosc_mission.planners import make_planner
from vosc_mission.service.step import StepState, compute_setpoint, plan_once, step_limits
from vosc_mission.sim import metrics
from vosc_mission.sim.simulator import (
    PLANT_LAG_S,
    SimSummary,
    SimulationError,
    resolve_seed,
    route_length,
    sense,
    time_budget,
    write_run,
)

RECIPROCAL_PLANNERS = ("vosc",)  # planners told the peers' reciprocal velocities
PROGRESS_EVERY_S = 1.0  # s of simulated time between progress callbacks


@dataclass(frozen=True)
class FleetSummary:
    """Outcome of one fleet run; the fields of summary.json."""

    success: bool  # every vehicle reached its goal, no contact of any kind
    mission: str
    planner: str
    share: float
    vehicles: int
    reached: int  # vehicles at their goal
    deadlocks: int  # vehicles neither at their goal nor in contact at the end (time-out)
    contact: bool  # any contact, vehicle-vehicle or vehicle-obstacle, between samples
    vehicle_contacts: int  # pairs of vehicles that touched
    obstacle_contacts: int  # vehicles that touched an obstacle
    min_vehicle_clearance_m: float | None  # centre distance - both body radii; None: 1 vehicle
    min_vehicle_clearance_t_s: float | None
    min_vehicle_clearance_pair: tuple[str, str] | None
    min_obstacle_clearance_m: float | None  # None without obstacles
    path_ratio_max: float  # path length / route length, worst vehicle (to its goal)
    path_ratio_mean: float
    flight_time_s: float  # last vehicle's goal time (or the end of the run)
    end_time_s: float
    steps: int
    rate_hz: float
    time_budget_s: float
    seed: int | None
    plan_ms_p50: float  # decision time per vehicle step (wall clock)
    plan_ms_p99: float
    per_vehicle: dict  # id -> SimSummary fields + path_ratio, min_peer_clearance_m, ...

    def to_dict(self) -> dict:
        return asdict(self)


def fleet_planner(name: str, mission, peer_ids: tuple[str, ...]) -> Planner:
    """A fresh planner `name` for one fleet vehicle: "vosc" is the CooperativeVoscPlanner
    (no local replanning around a threatening peer: fleet.planner), every other name
    the registry's planner (vosc_mission.planners)."""
    if name == "vosc":
        return CooperativeVoscPlanner(mission.route, mission.vehicle, mission.planner,
                                      mission.waypoints, peer_ids)
    return make_planner(name, mission)


def run_fleet(
    fleet: FleetMission,
    planner: str | Callable[[object], Planner] = "vosc",
    out_dir: Path | None = None,
    seed: int | None = None,
    rate_hz: float = 50.0,
    share: float | None = None,
    progress: Callable[[float], None] | None = None,
    world: World | None = None,
    mcap: bool = True,
    reciprocal: bool | None = None,
    tie_shift: float = TIE_SHIFT,
) -> FleetSummary:
    """Fly every vehicle of `fleet` with its own `planner` (a registry name, or a factory
    taking the vehicle's Mission) in lock step; see the module docstring.

    share overrides fleet.share; reciprocal (default: planner in RECIPROCAL_PLANNERS)
    says whether peers enter the planner through fleet.reciprocity.cooperative_view
    (with the right-hand tie-break's `tie_shift` m).
    Writes DIR/<id>/ (trajectory.csv, summary.json, obstacles.csv with the peers, and
    flight.mcap unless mcap is False), DIR/obstacles.csv and DIR/summary.json.
    """
    if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive number (got {rate_hz!r})")
    dt = 1.0 / rate_hz
    first = fleet.vehicles[0].mission
    used_seed = resolve_seed(first, seed)
    world = fleet.world(used_seed) if world is None else world
    name = planner if isinstance(planner, str) else "custom"
    share = fleet.share if share is None else float(share)
    if reciprocal is None:
        reciprocal = name in RECIPROCAL_PLANNERS
    rng = np.random.default_rng([0 if used_seed is None else used_seed, 7919])

    missions = [v.mission for v in fleet.vehicles]
    n = len(missions)
    plans = [fleet_planner(planner, m, fleet.ids) if isinstance(planner, str) else planner(m)
             for m in missions]
    monitors = [RouteMonitor(m.route, m.vehicle, m.planner, m.waypoints) for m in missions]
    radius = fleet.body_radius
    ids = fleet.ids
    noise = float(first.perception.position_noise)
    budget = max(time_budget(m) for m in missions)
    max_steps = int(math.ceil(budget * rate_hz)) + 1
    n_obs = len(world)

    t_log = np.zeros(max_steps)
    pos = np.zeros((max_steps, n, 3))
    vel = np.zeros((max_steps, n, 3))
    cmd_log = np.zeros((max_steps, n, 3))
    obs_log = np.zeros((max_steps, n_obs, 3))
    threats = np.zeros((max_steps, n), int)
    replanned = np.zeros((max_steps, n), bool)
    sensed_n = np.zeros((max_steps, n), int)
    plan_s = np.zeros((max_steps, n))
    modes: list[list[str]] = [[] for _ in range(n)]
    end_k = [-1] * n  # step of the goal (or of the planner stopping off it)
    reasons = ["timeout"] * n
    clipped = [0] * n
    shaping = [step_limits(m) for m in missions]  # the service's setpoint step, lock step
    states = [StepState() for _ in missions]

    p = np.array([m.start for m in missions], float)
    v = np.zeros((n, 3))
    everyone = np.arange(n)
    next_progress = PROGRESS_EVERY_S
    k = 0
    while True:
        t = k * dt
        truth = world.at(t)
        fleet_now = Obstacles(ids, p.copy(), v.copy(), radius, None)
        t_log[k], pos[k], vel[k], obs_log[k] = t, p, v, truth.position
        for i, m in enumerate(missions):
            lim = m.vehicle
            seen = sense(truth, p[i], lim.sensing_range, noise, rng)
            peers = sense(fleet_now.select(everyone != i), p[i], lim.sensing_range, noise, rng)
            if reciprocal:
                peers = cooperative_view(p[i], v[i], peers, share, tie_shift)
            sensed = concat(seen, peers)
            outcome = plan_once(plans[i], t, p[i].copy(), v[i].copy(), sensed,
                                time.perf_counter)
            sp = compute_setpoint(states[i], shaping[i], position=p[i], velocity=v[i],
                                  in_air=True, outcome=outcome, dt=dt, send_dt=dt)
            if sp.fatal_kind == "planner":
                raise SimulationError(f"vehicle {ids[i]!r}, planner {name!r}: {sp.fatal} "
                                      f"at t = {t:.3f} s")
            states[i] = sp.state
            decision = sp.decision
            plan_s[k, i] = outcome.plan_s
            cmd_log[k, i] = sp.command
            clipped[i] += sp.clipped
            if decision is not None:
                threats[k, i], replanned[k, i] = decision.threats, decision.replanned
            sensed_n[k, i] = len(sensed)
            modes[i].append(sp.mode)
            monitors[i].update(t, p[i])
            if end_k[i] < 0 and monitors[i].goal_reached:
                end_k[i], reasons[i] = k, "goal"
            elif end_k[i] < 0 and decision is not None and decision.goal_reached:
                end_k[i], reasons[i] = k, "planner_done"
        k += 1
        if min(end_k) >= 0 or k >= max_steps:
            break
        for i, m in enumerate(missions):
            p[i], v[i], _ = point_mass_step(p[i], v[i], cmd_log[k - 1, i], dt,
                                            m.vehicle.max_accel, PLANT_LAG_S)
        if progress is not None and t + dt >= next_progress:
            next_progress += PROGRESS_EVERY_S
            progress(min((t + dt) / budget, 1.0))

    t_log, pos, vel, cmd_log, obs_log = t_log[:k], pos[:k], vel[:k], cmd_log[:k], obs_log[:k]
    threats, replanned, sensed_n, plan_s = threats[:k], replanned[:k], sensed_n[:k], plan_s[:k]
    out = Path(out_dir) if out_dir is not None else None
    rows = {}
    pair_gap = np.full((n, n), np.inf)
    pair_t = np.full((n, n), np.nan)
    obstacle_gap: list[float] = []
    obstacle_contacts = 0
    for i, m in enumerate(missions):
        others = everyone != i
        peer_clear = metrics.clearance(t_log, pos[:, i], pos[:, others], radius[others],
                                       radius[i])
        obs_clear = metrics.clearance(t_log, pos[:, i], obs_log, world.radius, radius[i])
        pair_gap[i, others] = peer_clear.per_obstacle_m
        if peer_clear.min_clearance_m is not None:
            j = int(everyone[others][peer_clear.min_clearance_index])
            pair_t[i, j] = peer_clear.min_clearance_t_s
        if obs_clear.min_clearance_m is not None:
            obstacle_gap.append(obs_clear.min_clearance_m)
        obstacle_contacts += int(obs_clear.contact)
        summary = _vehicle_summary(m, name, used_seed, rate_hz, budget, k, end_k[i], reasons[i],
                                   t_log, pos[:, i], vel[:, i], replanned[:, i], plan_s[:, i],
                                   clipped[i], world, ids, others, obs_clear, peer_clear)
        path_ratio = summary.path_length_m / max(route_length(m.route), 1e-9)
        rows[ids[i]] = summary.to_dict() | {
            "path_ratio": path_ratio,
            "min_peer_clearance_m": peer_clear.min_clearance_m,
            "peer_contact": peer_clear.contact,
            "obstacle_contact": obs_clear.contact,
        }
        if out is not None:
            both = World.free(world.ids + tuple(ids[j] for j in everyone[others]),
                              np.zeros((n_obs + n - 1, 3)), np.zeros((n_obs + n - 1, 3)),
                              np.concatenate([world.radius, radius[others]]))
            write_run(out / ids[i], summary, t_log, pos[:, i], vel[:, i], cmd_log[:, i],
                      modes[i], threats[:, i], replanned[:, i], sensed_n[:, i], plan_s[:, i],
                      both, np.concatenate([obs_log, pos[:, others]], axis=1),
                      np.concatenate([np.zeros_like(obs_log), vel[:, others]], axis=1),
                      mcap=mcap)
    fleet_summary = _fleet_summary(fleet, name, share, used_seed, rate_hz, budget, k, t_log,
                                   rows, pair_gap, pair_t, obstacle_gap, obstacle_contacts,
                                   plan_s)
    if out is not None:
        _write_world(out, fleet_summary, t_log, world, obs_log)
    if progress is not None:
        progress(1.0)
    return fleet_summary


def _vehicle_summary(mission, planner: str, seed, rate_hz: float, budget: float, steps: int,
                     end: int, reason: str, t: np.ndarray, position: np.ndarray,
                     velocity: np.ndarray, replanned: np.ndarray, plan_s: np.ndarray,
                     clipped: int, world: World, ids: tuple[str, ...], others: np.ndarray,
                     obs_clear: metrics.Clearance, peer_clear: metrics.Clearance) -> SimSummary:
    """The single-vehicle summary of one vehicle: kinematics up to its goal (or the end),
    contact and clearance over the whole run against obstacles and peers."""
    upto = (end if end >= 0 else steps - 1) + 1
    peer_ids = tuple(ids[j] for j in np.flatnonzero(others))
    cands = [(c.min_clearance_m, c.min_clearance_t_s, c.min_clearance_index, names)
             for c, names in ((obs_clear, world.ids), (peer_clear, peer_ids))
             if c.min_clearance_m is not None]
    gap, gap_t, gap_i, gap_names = min(cands, key=lambda x: x[0]) if cands else (None,) * 4
    contacts = [(c.contact_t_s, names[c.contact_index])
                for c, names in ((obs_clear, world.ids), (peer_clear, peer_ids)) if c.contact]
    contact_t, contact_id = min(contacts) if contacts else (None, None)
    p50, p99, pmax = metrics.percentiles_ms(plan_s[:steps])
    reached = reason == "goal"
    return SimSummary(
        success=reached and not contacts, reached_goal=reached, contact=bool(contacts),
        min_clearance_m=gap, path_length_m=metrics.path_length(position[:upto]),
        flight_time_s=float(t[upto - 1]), max_speed_mps=metrics.max_speed(velocity[:upto]),
        max_accel_mps2=metrics.max_accel(t[:upto], velocity[:upto]),
        jerk_rms=metrics.jerk_rms(t[:upto], velocity[:upto]),
        replans=int(replanned[:steps].sum()), plan_ms_p50=p50, plan_ms_p99=p99,
        planner=planner, seed=seed, mission=mission.name, steps=steps, end_reason=reason,
        contact_t_s=contact_t, contact_id=contact_id, min_clearance_t_s=gap_t,
        min_clearance_id=None if gap_i is None else gap_names[gap_i],
        final_distance_m=float(np.linalg.norm(position[upto - 1] - mission.goal)),
        plan_ms_max=pmax, cmd_clipped=clipped, obstacles=len(world), rate_hz=float(rate_hz),
        time_budget_s=budget,
        geofence_violation_m=(
            None if mission.geofence is None
            else metrics.box_violation(position, mission.geofence[0], mission.geofence[1])),
    )


def _fleet_summary(fleet: FleetMission, planner: str, share: float, seed, rate_hz: float,
                   budget: float, steps: int, t: np.ndarray, rows: dict, pair_gap: np.ndarray,
                   pair_t: np.ndarray, obstacle_gap: list[float], obstacle_contacts: int,
                   plan_s: np.ndarray) -> FleetSummary:
    ids = fleet.ids
    n = len(ids)
    gap = np.minimum(pair_gap, pair_gap.T)
    upper = np.triu(np.ones((n, n), bool), k=1)
    finite = upper & np.isfinite(gap)
    vehicle_contacts = int((finite & (gap < 0.0)).sum())
    pair = t_min = g_min = None
    if finite.any():
        flat = np.where(finite, gap, np.inf)
        i, j = np.unravel_index(int(np.argmin(flat)), flat.shape)
        pair, g_min = (ids[i], ids[j]), float(gap[i, j])
        t_ij = pair_t[i, j] if np.isfinite(pair_t[i, j]) else pair_t[j, i]
        t_min = None if not np.isfinite(t_ij) else float(t_ij)
    reached = sum(r["reached_goal"] for r in rows.values())
    deadlocks = sum((not r["reached_goal"]) and not r["contact"] for r in rows.values())
    contact = vehicle_contacts > 0 or obstacle_contacts > 0
    ratios = [r["path_ratio"] for r in rows.values()]
    p50, p99, _ = metrics.percentiles_ms(plan_s.ravel())
    return FleetSummary(
        success=reached == n and not contact, mission=fleet.name, planner=planner,
        share=share, vehicles=n, reached=reached, deadlocks=deadlocks, contact=contact,
        vehicle_contacts=vehicle_contacts, obstacle_contacts=obstacle_contacts,
        min_vehicle_clearance_m=g_min, min_vehicle_clearance_t_s=t_min,
        min_vehicle_clearance_pair=pair,
        min_obstacle_clearance_m=min(obstacle_gap) if obstacle_gap else None,
        path_ratio_max=float(max(ratios)), path_ratio_mean=float(np.mean(ratios)),
        flight_time_s=float(max(r["flight_time_s"] for r in rows.values())),
        end_time_s=float(t[-1]), steps=steps, rate_hz=float(rate_hz), time_budget_s=budget,
        seed=seed, plan_ms_p50=p50, plan_ms_p99=p99, per_vehicle=rows,
    )


def _write_world(out: Path, summary: FleetSummary, t: np.ndarray, world: World,
                 obs_position: np.ndarray) -> None:
    """DIR/obstacles.csv (the world's obstacles, as the single-vehicle simulator writes
    them) and DIR/summary.json."""
    k, n = obs_position.shape[:2]
    from vosc_mission.sim.simulator import OBSTACLES_HEADER

    with (out / "obstacles.csv").open("w") as fh:
        fh.write(OBSTACLES_HEADER + "\n")
        if n:
            flat = obs_position.reshape(k * n, 3)
            rows = zip(np.repeat(t, n).tolist(), list(world.ids) * k, *flat.T.tolist(),
                       np.tile(world.radius, k).tolist(), strict=True)
            fh.write("\n".join(["%.6f,%s,%.6f,%.6f,%.6f,%.4f" % r for r in rows]) + "\n")
    (out / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
