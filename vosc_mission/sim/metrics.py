"""Run metrics from arrays, and a judge of run logs (trajectory.csv + obstacles.csv).

Pure functions on numpy arrays (the simulator, the bench and the flight-log judge share
them), plus readers for the two CSV files. Units: m, s, m/s, m/s^2, m/s^3, ENU.

Between samples, vehicle and obstacles are taken to move linearly, so the closest approach
inside each step is found in closed form (clearance and contact "between samples"). For
the simulator's constant-acceleration steps this chord is off the true path by at most
a dt^2 / 8 (0.3 mm at 50 Hz and 5 m/s^2).
"""

from __future__ import annotations

import csv
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from vosc_mission.mission import Mission

TRAJECTORY_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz")
OBSTACLE_COLUMNS = ("t", "id", "x", "y", "z", "radius")


class RunLogError(ValueError):
    """A trajectory.csv / obstacles.csv that cannot be judged. str() is one line."""


# --------------------------------------------------------------------------- kinematics


def path_length(position: np.ndarray) -> float:
    """Length (m) of the polyline through the positions (K, 3)."""
    p = np.asarray(position, float)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def max_speed(velocity: np.ndarray) -> float:
    """Largest speed (m/s) among the velocity samples (K, 3)."""
    v = np.asarray(velocity, float)
    return float(np.linalg.norm(v, axis=1).max()) if len(v) else 0.0


def accelerations(t: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Mean acceleration (K-1, 3) m/s^2 over each sample interval (forward differences)."""
    t = np.asarray(t, float)
    v = np.asarray(velocity, float)
    if len(t) < 2:
        return np.zeros((0, 3))
    dt = np.diff(t)
    dt = np.where(dt > 0, dt, np.inf)  # duplicate time stamps contribute nothing
    return np.diff(v, axis=0) / dt[:, None]


def max_accel(t: np.ndarray, velocity: np.ndarray) -> float:
    """Largest acceleration norm (m/s^2) from finite differences of the velocity."""
    a = accelerations(t, velocity)
    return float(np.linalg.norm(a, axis=1).max()) if len(a) else 0.0


def jerk_rms(t: np.ndarray, velocity: np.ndarray) -> float:
    """RMS of the jerk norm (m/s^3), second differences of the velocity.

    For a point mass with piecewise-constant acceleration this depends on the sample
    rate (an acceleration step of a over dt gives a jerk of a/dt): compare runs at the
    same rate only.
    """
    t = np.asarray(t, float)
    a = accelerations(t, velocity)
    if len(a) < 2:
        return 0.0
    mid = 0.5 * (t[1:] + t[:-1])
    dtm = np.diff(mid)
    dtm = np.where(dtm > 0, dtm, np.inf)
    j = np.diff(a, axis=0) / dtm[:, None]
    return float(np.sqrt(np.mean(np.sum(j * j, axis=1))))


def accel_energy(t: np.ndarray, velocity: np.ndarray) -> float:
    """Energy proxy (m^2/s^3): the integral of |a|^2 over the run, a from forward
    differences of the velocity (each interval's mean acceleration times its length).

    A brake-and-go costs it twice the change of speed, a steady turn its centripetal
    acceleration for as long as it lasts; like the jerk it compares runs at one rate only.
    """
    t = np.asarray(t, float)
    a = accelerations(t, velocity)
    if len(a) == 0:
        return 0.0
    dt = np.diff(t)
    return float(np.sum(np.sum(a * a, axis=1) * np.where(dt > 0, dt, 0.0)))


AVOIDING_MODES = ("avoid", "brake", "escape")  # planner modes that count as avoiding


def min_speed_avoiding(velocity: np.ndarray, modes, cruise: float,
                       reached: float = 0.9) -> float | None:
    """Smallest speed (m/s) at the samples whose planner mode is an avoiding one
    (AVOIDING_MODES), from the first sample at `reached` x cruise speed on (the take-off
    acceleration is no dip); None when no such sample exists.

    velocity (K, 3) m/s, modes (K,) strings, cruise m/s.
    """
    v = np.asarray(velocity, float)
    m = np.asarray(modes, dtype=object)
    if len(v) == 0 or len(m) != len(v):
        return None
    speed = np.linalg.norm(v, axis=1)
    up = np.flatnonzero(speed >= reached * cruise)
    if up.size == 0:
        return None
    avoiding = np.isin(m, AVOIDING_MODES)
    avoiding[: up[0]] = False
    return float(speed[avoiding].min()) if avoiding.any() else None


def percentiles_ms(durations_s: np.ndarray) -> tuple[float, float, float]:
    """(p50, p99, max) in milliseconds of durations given in seconds; zeros if empty."""
    d = np.asarray(durations_s, float)
    if d.size == 0:
        return 0.0, 0.0, 0.0
    p50, p99 = np.percentile(d, [50.0, 99.0]) * 1e3
    return float(p50), float(p99), float(d.max() * 1e3)


# --------------------------------------------------------------------------- clearance


def segment_min_distance(rel0: np.ndarray, rel1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of relative positions moving linearly from rel0 to rel1.

    rel0, rel1: (..., 3) m (obstacle minus vehicle at the start and end of a step).
    Returns (distance (...) m, s (...) in [0, 1], the fraction of the step where it occurs).
    """
    r0 = np.asarray(rel0, float)
    d = np.asarray(rel1, float) - r0
    dd = np.sum(d * d, axis=-1)
    num = -np.sum(r0 * d, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dd > 0.0, num / np.where(dd > 0.0, dd, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    closest = r0 + s[..., None] * d
    return np.linalg.norm(closest, axis=-1), s


@dataclass(frozen=True)
class Clearance:
    """Closest approach of a run. Clearance = centre distance - obstacle r - body r (m)."""

    min_clearance_m: float | None  # None when there was no obstacle
    min_clearance_t_s: float | None  # time of the closest approach
    min_clearance_index: int | None  # obstacle index (column of obs_position)
    per_obstacle_m: np.ndarray  # (N,) min clearance per obstacle, inf if never valid
    contact: bool  # clearance < 0 at some instant, between samples included
    contact_t_s: float | None  # first instant the clearance reaches 0 (s)
    contact_index: int | None = None  # obstacle index of that first contact


def clearance(
    t: np.ndarray,
    position: np.ndarray,
    obs_position: np.ndarray,
    obs_radius: np.ndarray,
    body_radius: float,
    valid: np.ndarray | None = None,
) -> Clearance:
    """Minimum clearance over a run, between samples too, vectorised over obstacles.

    t (K,) s; position (K, 3) m; obs_position (K, N, 3) m on the same time stamps;
    obs_radius (N,) m; valid (K, N) bool marks samples where an obstacle exists (a step
    counts only when both its ends are valid). Contact: clearance < 0.
    """
    t = np.asarray(t, float)
    p = np.asarray(position, float)
    o = np.asarray(obs_position, float).reshape(len(t), -1, 3)
    n = o.shape[1]
    radius = np.asarray(obs_radius, float).reshape(n)
    none = Clearance(None, None, None, np.full(n, np.inf), False, None, None)
    if n == 0 or len(t) == 0:
        return none
    ok = np.ones((len(t), n), bool) if valid is None else np.asarray(valid, bool)
    rel = o - p[:, None, :]
    reach = radius[None, :] + float(body_radius)
    # at the samples (covers obstacles seen at one isolated sample)
    gap_pt = np.where(ok, np.linalg.norm(rel, axis=-1) - reach, np.inf)
    # inside each step, closed form
    dist, s = segment_min_distance(rel[:-1], rel[1:])
    gap_seg = np.where(ok[:-1] & ok[1:], dist - reach, np.inf)
    t_seg = t[:-1, None] + s * np.diff(t)[:, None]
    gap = np.vstack([gap_seg, gap_pt])
    t_at = np.vstack([t_seg, np.broadcast_to(t[:, None], gap_pt.shape)])
    if not np.isfinite(gap).any():
        return none
    k, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
    touching = gap < 0.0
    contact = bool(touching.any())
    contact_t, contact_j = _first_contact(t, rel, reach, ok) if contact else (None, None)
    return Clearance(
        float(gap[k, j]), float(t_at[k, j]), int(j), gap.min(axis=0), contact, contact_t,
        contact_j,
    )


def _first_contact(
    t: np.ndarray, rel: np.ndarray, reach: np.ndarray, ok: np.ndarray
) -> tuple[float, int]:
    """Earliest time (s) at which |rel| = reach, from the linear motion in each step, and
    the obstacle's index."""
    n = rel.shape[1]
    times = np.where(ok & (np.linalg.norm(rel, axis=-1) < reach), t[:, None], np.inf)
    if len(t) >= 2:
        r0, d = rel[:-1], rel[1:] - rel[:-1]
        a = np.sum(d * d, axis=-1)
        b = np.sum(r0 * d, axis=-1)
        c = np.sum(r0 * r0, axis=-1) - reach**2
        disc = b * b - a * c
        seg = ok[:-1] & ok[1:] & (a > 0) & (disc >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (-b - np.sqrt(np.where(seg, disc, 0.0))) / np.where(seg, a, 1.0)
        hit = seg & (s >= 0.0) & (s <= 1.0)
        seg_t = np.where(hit, t[:-1, None] + s * np.diff(t)[:, None], np.inf)
        times = np.vstack([times, seg_t])
    k = int(np.argmin(times))
    return float(times.flat[k]), k % n


def box_violation(position: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Largest distance (m) of a position (K, 3) outside the box [lower, upper]; 0 inside."""
    p = np.asarray(position, float)
    out = np.maximum(np.asarray(lower, float) - p, 0.0) + np.maximum(p - np.asarray(upper, float), 0.0)
    return float(np.linalg.norm(out, axis=1).max()) if len(p) else 0.0


def goal_reached_index(position: np.ndarray, goal: np.ndarray, tolerance: float) -> int | None:
    """Index of the first sample within `tolerance` m of `goal`, or None."""
    dist = np.linalg.norm(np.asarray(position, float) - np.asarray(goal, float), axis=1)
    hits = np.nonzero(dist <= tolerance)[0]
    return int(hits[0]) if hits.size else None


# --------------------------------------------------------------------------- run logs


@dataclass(frozen=True)
class TrajectoryLog:
    t: np.ndarray  # (K,) s
    position: np.ndarray  # (K, 3) m ENU
    velocity: np.ndarray  # (K, 3) m/s ENU


@dataclass(frozen=True)
class ObstacleLog:
    """Long-format obstacle samples: row i is obstacle ids[index[i]] at time t[i]."""

    t: np.ndarray  # (R,) s
    index: np.ndarray  # (R,) int into ids
    position: np.ndarray  # (R, 3) m ENU
    radius: np.ndarray  # (N,) m, largest radius logged per id
    ids: tuple[str, ...]

    def on_grid(self, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (K, N, 3) linearly interpolated onto `grid` (K,) s and validity (K, N).

        An obstacle is valid only inside the time span where it was logged.
        """
        grid = np.asarray(grid, float)
        n = len(self.ids)
        out = np.zeros((len(grid), n, 3))
        valid = np.zeros((len(grid), n), bool)
        # fast path: every obstacle logged on exactly the grid (the simulator's own files)
        if n and len(self.t) == n * len(grid):
            tt = self.t.reshape(len(grid), n)
            ii = self.index.reshape(len(grid), n)
            if np.array_equal(tt, np.repeat(grid[:, None], n, axis=1)) and np.array_equal(
                ii, np.broadcast_to(np.arange(n), ii.shape)
            ):
                return self.position.reshape(len(grid), n, 3).copy(), np.ones_like(valid)
        order = np.lexsort((self.t, self.index))
        t, idx, pos = self.t[order], self.index[order], self.position[order]
        bounds = np.searchsorted(idx, np.arange(n + 1))
        for j in range(n):  # per-id interpolation: log judging only, not a hot path
            lo, hi = bounds[j], bounds[j + 1]
            tj = t[lo:hi]
            inside = (grid >= tj[0]) & (grid <= tj[-1])
            valid[:, j] = inside
            for axis in range(3):
                out[:, j, axis] = np.interp(grid, tj, pos[lo:hi, axis])
        return out, valid


def _header(path: Path) -> list[str]:
    with path.open(newline="") as fh:
        row = next(csv.reader(fh), None)
    if row is None:
        raise RunLogError(f"{path}: empty file")
    return [c.strip() for c in row]


def read_trajectory(path: str | Path) -> TrajectoryLog:
    """Read trajectory.csv (header t,x,y,z,vx,vy,vz first, extra columns ignored)."""
    path = Path(path)
    header = _header(path)
    if tuple(header[:7]) != TRAJECTORY_COLUMNS:
        raise RunLogError(f"{path}: header must start with {','.join(TRAJECTORY_COLUMNS)}")
    try:
        with warnings.catch_warnings():  # no rows: reported below as "no samples"
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(7), ndmin=2,
                              quotechar='"')
    except ValueError as exc:
        raise RunLogError(f"{path}: unreadable numbers ({exc})") from None
    if len(data) == 0:
        raise RunLogError(f"{path}: no samples")
    if not np.isfinite(data).all():
        raise RunLogError(f"{path}: non-finite values")
    return TrajectoryLog(data[:, 0], data[:, 1:4], data[:, 4:7])


def read_obstacles(path: str | Path) -> ObstacleLog:
    """Read obstacles.csv (header t,id,x,y,z,radius)."""
    path = Path(path)
    header = _header(path)
    if tuple(header[:6]) != OBSTACLE_COLUMNS:
        raise RunLogError(f"{path}: header must start with {','.join(OBSTACLE_COLUMNS)}")
    try:
        with warnings.catch_warnings():  # a header-only file is a valid empty log
            warnings.simplefilter("ignore", UserWarning)
            raw = np.loadtxt(path, delimiter=",", skiprows=1, usecols=range(6), dtype=str,
                             ndmin=2, quotechar='"')
        nums = raw[:, [0, 2, 3, 4, 5]].astype(float)
    except ValueError as exc:
        raise RunLogError(f"{path}: unreadable numbers ({exc})") from None
    if len(raw) and not np.isfinite(nums).all():
        raise RunLogError(f"{path}: non-finite values")
    ids, index = np.unique(raw[:, 1], return_inverse=True) if len(raw) else ([], np.zeros(0, int))
    radius = np.zeros(len(ids))
    if len(raw):
        np.maximum.at(radius, index, nums[:, 4])
    return ObstacleLog(
        nums[:, 0], np.asarray(index, int), nums[:, 1:4], radius, tuple(str(i) for i in ids)
    )


@dataclass(frozen=True)
class RunJudgement:
    """Verdict on a logged run (simulated or flown)."""

    success: bool  # reached the goal with no contact
    reached_goal: bool
    contact: bool
    contact_t_s: float | None
    contact_id: str | None  # obstacle of the first contact
    min_clearance_m: float | None
    min_clearance_t_s: float | None
    min_clearance_id: str | None
    path_length_m: float  # from t_start up to the goal (or to the end of the log)
    flight_time_s: float  # from mission time t_start to the goal (or to the last sample)
    max_speed_mps: float
    max_accel_mps2: float
    jerk_rms: float
    final_distance_m: float  # distance to the goal at the last sample used
    contact_after_goal: bool = False  # contact in the rows logged after the goal

    def to_dict(self) -> dict:
        return asdict(self)


def judge_arrays(
    traj: TrajectoryLog,
    obstacles: ObstacleLog,
    goal: np.ndarray,
    goal_tolerance: float,
    body_radius: float,
    t_start: float = 0.0,
    goal_t: float | None = None,
) -> RunJudgement:
    """Judge a run from arrays: goal, contact and clearance (between samples), kinematics.

    The vehicle and the obstacles are put on the union of their time stamps (inside the
    trajectory's span) by linear interpolation. The mission starts at `t_start` (s, mission
    time 0; flight logs may hold earlier rows, e.g. the take-off) and ends at the first
    sample from then on within `goal_tolerance` of the goal. Contact and clearance cover
    everything logged up to that end (take-off included); path length, flight time, speed,
    acceleration and jerk cover t_start to the end; `contact_after_goal` reports contact in
    the rows logged after the goal (hold, landing).
    """
    t = traj.t
    grid = np.union1d(t, obstacles.t[(obstacles.t >= t[0]) & (obstacles.t <= t[-1])])
    pos = np.column_stack([np.interp(grid, t, traj.position[:, i]) for i in range(3)])
    vel = np.column_stack([np.interp(grid, t, traj.velocity[:, i]) for i in range(3)])
    first = int(np.searchsorted(grid, t_start, side="left"))
    first = min(first, len(grid) - 1)
    if goal_t is None:
        hit = goal_reached_index(pos[first:], goal, goal_tolerance)
        hit = None if hit is None else hit + first
    elif not np.isfinite(goal_t):
        hit = None  # the route was never flown to its end
    else:
        hit = min(int(np.searchsorted(grid, goal_t, side="left")), len(grid) - 1)
    end = len(grid) if hit is None else hit + 1
    obs_pos, valid = obstacles.on_grid(grid)
    c = clearance(grid[:end], pos[:end], obs_pos[:end], obstacles.radius, body_radius,
                  valid[:end])
    after = False
    if end < len(grid):
        tail = slice(end - 1, len(grid))
        after = clearance(grid[tail], pos[tail], obs_pos[tail], obstacles.radius, body_radius,
                          valid[tail]).contact
    cid = None if c.min_clearance_index is None else str(obstacles.ids[c.min_clearance_index])
    fly = slice(first, end)
    return RunJudgement(
        success=hit is not None and not c.contact,
        reached_goal=hit is not None,
        contact=c.contact,
        contact_t_s=c.contact_t_s,
        contact_id=None if c.contact_index is None else str(obstacles.ids[c.contact_index]),
        min_clearance_m=c.min_clearance_m,
        min_clearance_t_s=c.min_clearance_t_s,
        min_clearance_id=cid,
        path_length_m=path_length(pos[fly]),
        flight_time_s=float(grid[end - 1] - grid[first]),
        max_speed_mps=max_speed(vel[fly]),
        max_accel_mps2=max_accel(grid[fly], vel[fly]),
        jerk_rms=jerk_rms(grid[fly], vel[fly]),
        final_distance_m=float(np.linalg.norm(pos[end - 1] - np.asarray(goal, float))),
        contact_after_goal=after,
    )


def judge_run(
    trajectory_csv: str | Path, obstacles_csv: str | Path, mission: Mission,
    t_start: float = 0.0,
    goal_slack: float = 0.0,
) -> RunJudgement:
    """Judge logged files against a mission: goal reached, contact, clearance, kinematics.

    Goal = last route point, reached only once the route has been flown to it (every
    waypoint passed in order: core.route.RouteMonitor over the logged positions, so a
    route that ends where it starts is not done at its start), tolerance =
    mission.planner.goal_tolerance; body radius from mission.vehicle, mission start at
    t_start (see judge_arrays). `goal_slack` (m) widens the goal's tolerance for a true
    trajectory flown on an estimate that wanders from it (the vehicle can be at its goal only
    to within its estimate's error). Raises RunLogError for unreadable files.
    """
    traj = read_trajectory(trajectory_csv)
    if goal_slack:
        planner = replace(mission.planner,
                          goal_tolerance=mission.planner.goal_tolerance + goal_slack)
        mission = replace(mission, planner=planner)
    return judge_arrays(
        traj,
        read_obstacles(obstacles_csv),
        np.asarray(mission.route[-1], float),
        float(mission.planner.goal_tolerance),
        float(mission.vehicle.body_radius),
        t_start,
        goal_t=route_goal_time(traj, mission, t_start),
    )


def route_goal_time(traj: TrajectoryLog, mission: Mission, t_start: float = 0.0) -> float:
    """Mission time (s) at which the logged flight has passed every waypoint in order and
    reached the goal (core.route.RouteMonitor); inf if it never did."""
    from vosc_mission.core.route import RouteMonitor

    mon = RouteMonitor(mission.route, mission.vehicle, mission.planner, mission.waypoints)
    for t, p in zip(traj.t, traj.position, strict=True):
        if t < t_start:
            continue
        mon.update(float(t), p)
        if mon.goal_reached:
            return float(t)
    return float("inf")
