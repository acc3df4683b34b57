"""Judge a flight on PX4 SITL from PX4's own telemetry, not from the service's log.

Virtual obstacles live in the mission's frame, PX4's local (EKF) frame: the judge reads
PX4's LOCAL_POSITION_NED from the GCS link (a stream the service never sees) for contact,
clearance, speed and tracking. SIH's true state is read too: the truth's distance to the
estimate is the estimator's error (0.4-1.1 m in height measured on SIH), which a real
obstacle at a surveyed position would add to the clearance; it is reported, not judged.
So is the truth's lowest height above SIH's ground: in the indoor room the vehicle, at
0.7 m by PX4's estimate, can be on the floor by the truth.
The truth is aligned to the local frame once, before arming (the service's "ready" event).
Mission time t = unix time - the "offboard_started" event's unix time.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vosc_mission.mission import Mission

# m: SIH's truth this close to its ground plane (its z at rest on the ground is 0) is
# taken as the vehicle on the floor.
FLOOR_CONTACT_M = 0.05


@dataclass
class SitlVerdict:
    goal_reached: bool
    goal_distance_m: float  # estimated distance to the goal when the service declared arrival
    contact: bool
    min_clearance_m: float | None  # over every virtual obstacle, PX4's estimate
    closest_obstacle: str | None
    flight_time_s: float
    max_speed_mps: float  # PX4's estimate, offboard start to arrival
    speed_ratio: float  # max_speed_mps / the mission's max_speed
    velocity_error_p99_mps: float  # p99 of |commanded - flown velocity| at the same instant
    true_min_clearance_m: float | None  # the same from SIH's truth (estimator error included)
    estimate_error_p99_m: float  # p99 of |truth - estimate| over the mission
    true_min_height_m: float  # SIH's truth: lowest height above its ground during the mission
    floor_contact: bool  # true_min_height_m within FLOOR_CONTACT_M of the ground (a failure)

    def as_dict(self) -> dict:
        return asdict(self)


def _events(log_dir: Path) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for line in (log_dir / "events.jsonl").read_text().splitlines():
        rec = json.loads(line)
        out.setdefault(rec["event"], rec)
    return out


def _clearance(t: np.ndarray, pos: np.ndarray, mission: Mission) -> tuple[float | None, str | None]:
    world = mission.world()
    if not len(world):
        return None, None
    body = mission.vehicle.body_radius
    clear = np.array([np.linalg.norm(world.at(ti).position - pi, axis=1) - world.radius - body
                      for ti, pi in zip(t, pos, strict=True)])
    j, i = np.unravel_index(int(np.argmin(clear)), clear.shape)
    return float(clear[j, i]), world.ids[i]


def judge_sitl(estimate: np.ndarray, truth: np.ndarray, log_dir: Path,
               mission: Mission) -> SitlVerdict:
    """Verdict from PX4's estimate and SIH's truth rows (unix, x, y, z, vx, vy, vz ENU)
    and the service's events (for the mission clock and the moment it declared arrival)."""
    ev = _events(log_dir)
    t0 = float(ev["offboard_started"]["unix"])
    end = ev.get("goal_reached") or ev.get("end_of_mission")
    t_end = float(end["unix"]) - t0
    t = estimate[:, 0] - t0
    flying = (t >= 0.0) & (t <= t_end)
    if not flying.any():
        raise AssertionError("no PX4 local position recorded during the mission")
    tf, pf, vf = t[flying], estimate[flying, 1:4], estimate[flying, 4:7]
    min_c, closest = _clearance(tf, pf, mission)
    speed = np.linalg.norm(vf, axis=1)
    goal_d = float(np.linalg.norm(pf[-1] - mission.goal))
    # the truth, aligned once before arming, and its distance to the estimate
    ready = ev["ready"]
    k = int(np.argmin(np.abs(truth[:, 0] - float(ready["unix"]))))
    true_pos = truth[:, 1:4] + (np.asarray(ready["position_enu"], float) - truth[k, 1:4])
    tt = truth[:, 0] - t0
    tflying = (tt >= 0.0) & (tt <= t_end)
    true_c, _ = _clearance(tt[tflying], true_pos[tflying], mission)
    est_at = np.stack([np.interp(tt[tflying], t, estimate[:, 1 + a]) for a in range(3)], axis=1)
    est_err = np.linalg.norm(true_pos[tflying] - est_at, axis=1)
    # SIH's own frame, before the alignment: z = 0 is its ground (where the vehicle stood)
    height = float(truth[tflying, 3].min()) if tflying.any() else float("nan")
    return SitlVerdict(
        goal_reached="goal_reached" in ev, goal_distance_m=round(goal_d, 3),
        contact=min_c is not None and min_c < 0.0,
        min_clearance_m=None if min_c is None else round(min_c, 3), closest_obstacle=closest,
        flight_time_s=round(t_end, 2), max_speed_mps=round(float(speed.max()), 3),
        speed_ratio=round(float(speed.max()) / mission.vehicle.max_speed, 3),
        velocity_error_p99_mps=round(_velocity_error(log_dir, tf, vf), 3),
        true_min_clearance_m=None if true_c is None else round(true_c, 3),
        estimate_error_p99_m=round(float(np.percentile(est_err, 99)), 3) if est_err.size else float("nan"),
        true_min_height_m=round(height, 3), floor_contact=height <= FLOOR_CONTACT_M,
    )


def _velocity_error(log_dir: Path, t_truth: np.ndarray, v_truth: np.ndarray) -> float:
    """p99 of |commanded - true velocity| (m/s) over the mission, at the truth's instants."""
    import csv

    with (log_dir / "trajectory.csv").open() as fh:
        rows = [(float(r["t"]), float(r["cmd_vx"]), float(r["cmd_vy"]), float(r["cmd_vz"]))
                for r in csv.DictReader(fh) if r["t"]]
    if len(rows) < 2:
        return float("nan")
    cmd = np.array(rows)
    inside = (t_truth >= cmd[0, 0]) & (t_truth <= cmd[-1, 0])
    tt = t_truth[inside]
    c = np.stack([np.interp(tt, cmd[:, 0], cmd[:, k]) for k in (1, 2, 3)], axis=1)
    return float(np.percentile(np.linalg.norm(c - v_truth[inside], axis=1), 99))
