"""Run metrics: known answers, properties, and the judge of run logs on foreign time grids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vosc_mission.sim import metrics
from vosc_mission.sim.metrics import ObstacleLog, RunLogError, TrajectoryLog

finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, (3,), elements=finite)


def test_path_length_known() -> None:
    square = np.array([[0, 0, 0], [3, 0, 0], [3, 4, 0], [0, 4, 0], [0, 0, 0]], float)
    assert metrics.path_length(square) == pytest.approx(14.0)
    assert metrics.path_length(square[:1]) == 0.0
    assert metrics.path_length(np.array([[0, 0, 0], [1, 2, 2]], float)) == pytest.approx(3.0)


def test_accel_and_jerk_known_answers() -> None:
    t = np.arange(0.0, 5.0, 0.02)
    c = 0.7  # jerk (m/s^3): v = c t^2 / 2 along x, a = c t
    v = np.zeros((len(t), 3))
    v[:, 0] = 0.5 * c * t**2
    assert metrics.jerk_rms(t, v) == pytest.approx(c, rel=1e-9)
    assert metrics.max_accel(t, v) == pytest.approx(c * (t[-1] - 0.01), rel=1e-9)
    lin = np.outer(t, [1.0, 2.0, 2.0])  # constant acceleration 3 m/s^2, zero jerk
    assert metrics.max_accel(t, lin) == pytest.approx(3.0)
    assert metrics.jerk_rms(t, lin) == pytest.approx(0.0, abs=1e-9)
    assert metrics.max_speed(lin) == pytest.approx(3.0 * t[-1])


def test_accel_energy_known_answers() -> None:
    t = np.arange(0.0, 4.0 + 1e-9, 0.02)
    lin = np.outer(t, [0.0, 3.0, 4.0])  # constant 5 m/s^2 for 4 s: 25 x 4
    assert metrics.accel_energy(t, lin) == pytest.approx(100.0, rel=1e-9)
    # a brake from 8 m/s to rest and back at 4 m/s^2 (2 s each): 16 x 4 s, as a steady
    # turn at 4 m/s^2 for 4 s costs
    v = np.zeros((len(t), 3))
    v[:, 0] = np.abs(8.0 - 4.0 * t)
    assert metrics.accel_energy(t, v) == pytest.approx(64.0, rel=1e-9)
    w = 0.5  # rad/s: |v| = 8 m/s turning at 4 m/s^2
    turn = 8.0 * np.column_stack([np.cos(w * t), np.sin(w * t), 0.0 * t])
    assert metrics.accel_energy(t, turn) == pytest.approx(64.0, rel=1e-3)
    assert metrics.accel_energy(t, np.ones((len(t), 3))) == 0.0
    assert metrics.accel_energy(t[:1], lin[:1]) == 0.0


def test_min_speed_avoiding() -> None:
    speed = np.array([0.0, 1.0, 4.5, 5.0, 3.0, 2.0, 4.0, 5.0, 1.0])
    v = np.column_stack([speed, 0 * speed, 0 * speed])
    modes = ["avoid", "avoid", "track", "track", "avoid", "brake", "avoid", "track", "done"]
    # the take-off (before 0.9 x 5 m/s) and the samples in track / done do not count
    assert metrics.min_speed_avoiding(v, modes, 5.0) == 2.0
    assert metrics.min_speed_avoiding(v, ["track"] * len(speed), 5.0) is None
    assert metrics.min_speed_avoiding(v, modes, 6.0) is None  # never at cruise
    assert metrics.min_speed_avoiding(v, modes[:-1], 5.0) is None  # modes not aligned


def test_percentiles_ms() -> None:
    d = np.arange(1, 101) * 1e-3  # 1..100 ms
    p50, p99, pmax = metrics.percentiles_ms(d)
    assert p50 == pytest.approx(50.5) and p99 == pytest.approx(99.01) and pmax == pytest.approx(100)
    assert metrics.percentiles_ms(np.zeros(0)) == (0.0, 0.0, 0.0)


def test_segment_min_distance_known() -> None:
    d, s = metrics.segment_min_distance(np.array([-5.0, 1.0, 0.0]), np.array([5.0, 1.0, 0.0]))
    assert d == pytest.approx(1.0) and s == pytest.approx(0.5)
    d, s = metrics.segment_min_distance(np.array([2.0, 0, 0]), np.array([5.0, 0, 0]))
    assert d == pytest.approx(2.0) and s == 0.0  # receding: the start is closest
    d, s = metrics.segment_min_distance(np.array([5.0, 0, 0]), np.array([2.0, 0, 0]))
    assert d == pytest.approx(2.0) and s == 1.0
    d, s = metrics.segment_min_distance(np.array([0, 3.0, 4.0]), np.array([0, 3.0, 4.0]))
    assert d == pytest.approx(5.0) and s == 0.0  # no relative motion, no division by zero


@settings(max_examples=200, deadline=None)
@given(vec3, vec3)
def test_segment_min_distance_is_the_minimum(r0: np.ndarray, r1: np.ndarray) -> None:
    d, s = metrics.segment_min_distance(r0, r1)
    dense = np.linspace(0, 1, 2001)
    along = np.linalg.norm(r0 + dense[:, None] * (r1 - r0), axis=1)
    assert 0.0 <= s <= 1.0
    assert d <= along.min() + 1e-9
    assert d >= along.min() - np.linalg.norm(r1 - r0) / 2000 - 1e-9
    assert d == pytest.approx(np.linalg.norm(r0 + s * (r1 - r0)), abs=1e-9)


def test_clearance_vectorised_and_validity() -> None:
    t = np.array([0.0, 1.0, 2.0])
    pos = np.zeros((3, 3))
    obs = np.zeros((3, 2, 3))
    obs[:, 0] = [[-4, 1, 0], [4, 1, 0], [8, 1, 0]]  # passes 1 m away between t=0 and 1
    obs[:, 1] = [[0, 0.2, 0], [0, 0.2, 0], [0, 0.2, 0]]  # would be contact, but never valid...
    valid = np.array([[True, False], [True, False], [True, True]])  # ...except at t=2
    c = metrics.clearance(t, pos, obs, np.array([0.5, 0.5]), 0.1, valid)
    assert c.per_obstacle_m[0] == pytest.approx(0.4)
    assert c.per_obstacle_m[1] == pytest.approx(0.2 - 0.6)  # its one valid sample counts
    assert c.contact and c.contact_t_s == pytest.approx(2.0)
    assert c.min_clearance_index == 1
    none = metrics.clearance(t, pos, np.zeros((3, 0, 3)), np.zeros(0), 0.1)
    assert none.min_clearance_m is None and not none.contact


def _passing_logs(traj_rate: float, obs_rate: float) -> tuple[TrajectoryLog, ObstacleLog]:
    """Vehicle along x at 2 m/s; obstacle along y at 3 m/s, crossing 0.5 m above its path."""
    tv = np.arange(0.0, 10.0 + 1e-9, 1 / traj_rate)
    traj = TrajectoryLog(tv, np.outer(tv, [2.0, 0, 0]), np.tile([2.0, 0, 0], (len(tv), 1)))
    to = np.arange(0.0, 10.0 + 1e-9, 1 / obs_rate)
    # at t = 5 the vehicle is at (10, 0, 0), the obstacle at (10, 0, 0.5)
    opos = np.column_stack([np.full_like(to, 10.0), 3.0 * (to - 5.0), np.full_like(to, 0.5)])
    obs = ObstacleLog(to, np.zeros(len(to), int), opos, np.array([0.2]), ("crosser",))
    return traj, obs


@pytest.mark.parametrize(("traj_rate", "obs_rate"), [(50.0, 50.0), (50.0, 7.0), (3.0, 20.0)])
def test_judge_on_different_time_grids(traj_rate: float, obs_rate: float) -> None:
    traj, obs = _passing_logs(traj_rate, obs_rate)
    j = metrics.judge_arrays(traj, obs, np.array([20.0, 0, 0]), 0.3, 0.1)
    # exact closest approach of the two straight motions: relative = (10-2t, 3t-15, 0.5)
    tt = np.linspace(0, 10, 200001)
    exact = np.sqrt((10 - 2 * tt) ** 2 + (3 * tt - 15) ** 2 + 0.25).min() - 0.3
    assert j.min_clearance_m == pytest.approx(exact, abs=1e-6)
    assert j.contact is False and j.reached_goal and j.success
    assert j.min_clearance_id == "crosser"
    assert j.path_length_m == pytest.approx(20.0 - 0.0, abs=0.6)
    assert j.flight_time_s <= 10.0


def test_judge_obstacle_outside_its_logged_span_is_ignored() -> None:
    traj, obs = _passing_logs(50.0, 20.0)
    late = obs.t > 6.0  # only logged after the crossing
    obs = ObstacleLog(obs.t[late], obs.index[late], obs.position[late], obs.radius, obs.ids)
    j = metrics.judge_arrays(traj, obs, np.array([20.0, 0, 0]), 0.3, 0.1)
    assert j.min_clearance_t_s >= 6.0 - 1e-9


def test_judge_contact_and_goal_cut(tmp_path: Path) -> None:
    t = np.arange(0.0, 5.0 + 1e-9, 0.1)
    pos = np.outer(t, [1.0, 0, 0])
    traj = TrajectoryLog(t, pos, np.tile([1.0, 0, 0], (len(t), 1)))
    # an obstacle sitting beyond the goal: only reachable if the run is not cut at the goal
    obs = ObstacleLog(np.array([0.0, 5.0]), np.array([0, 0]), np.array([[4.5, 0, 0]] * 2),
                      np.array([0.3]), ("past-goal",))
    j = metrics.judge_arrays(traj, obs, np.array([3.0, 0, 0]), 0.2, 0.0)
    assert j.reached_goal and not j.contact
    assert j.flight_time_s == pytest.approx(2.8, abs=1e-9)  # first sample within 0.2 m
    assert j.min_clearance_m == pytest.approx(4.5 - 2.8 - 0.3, abs=1e-9)
    j2 = metrics.judge_arrays(traj, obs, np.array([30.0, 0, 0]), 0.2, 0.0)
    assert j2.contact and not j2.reached_goal and not j2.success
    assert j2.contact_t_s == pytest.approx(4.2, abs=1e-9)


def test_read_logs_errors(tmp_path: Path) -> None:
    bad = tmp_path / "trajectory.csv"
    bad.write_text("time,x,y,z,vx,vy,vz\n0,0,0,0,0,0,0\n")
    with pytest.raises(RunLogError, match="header"):
        metrics.read_trajectory(bad)
    bad.write_text("t,x,y,z,vx,vy,vz\n0,0,zero,0,0,0,0\n")
    with pytest.raises(RunLogError, match="unreadable"):
        metrics.read_trajectory(bad)
    bad.write_text("t,x,y,z,vx,vy,vz\n0,0,nan,0,0,0,0\n")
    with pytest.raises(RunLogError, match="non-finite"):
        metrics.read_trajectory(bad)
    bad.write_text("")
    with pytest.raises(RunLogError, match="empty"):
        metrics.read_trajectory(bad)
    obs = tmp_path / "obstacles.csv"
    obs.write_text("t,id,x,y,z,radius\n")
    log = metrics.read_obstacles(obs)
    assert log.ids == () and len(log.t) == 0
    obs.write_text("t,id,x,y,z,radius\n0,a,1,2,3,0.5\n0.1,b,1,2,3,0.7\n0.1,a,1,2,3,0.5\n")
    log = metrics.read_obstacles(obs)
    assert log.ids == ("a", "b") and log.radius.tolist() == [0.5, 0.7]
    assert log.index.tolist() == [0, 1, 0]


def test_header_only_trajectory_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "trajectory.csv"
    bad.write_text("t,x,y,z,vx,vy,vz,mode\n")
    with pytest.raises(RunLogError, match="no samples"):
        metrics.read_trajectory(bad)


def test_first_contact_obstacle_differs_from_deepest() -> None:
    t = np.arange(0.0, 4.0 + 1e-9, 0.5)
    pos = np.outer(t, [1.0, 0, 0])  # x = t
    obs = np.zeros((len(t), 2, 3))
    obs[:, 0] = [1.0, 0.4, 0]  # grazed first (clearance -0.1 around t = 1)
    obs[:, 1] = [3.0, 0.0, 0]  # hit dead centre later (clearance -0.5 at t = 3)
    c = metrics.clearance(t, pos, obs, np.array([0.5, 0.5]), 0.0)
    assert c.contact and c.contact_index == 0 and c.min_clearance_index == 1
    assert c.contact_t_s == pytest.approx(1.0 - 0.3, abs=1e-9)  # |(1-t, 0.4)| = 0.5
    assert c.min_clearance_m == pytest.approx(-0.5)


def test_quoted_ids_and_extra_columns(tmp_path: Path) -> None:
    obs = tmp_path / "obstacles.csv"
    obs.write_text('t,id,x,y,z,radius,vx,vy,vz,sigma\n0,"a,b",1,2,3,0.5,0,0,0,0\n'
                   '0,plain,4,5,6,0.25,1,1,1,0.1\n')
    log = metrics.read_obstacles(obs)
    assert log.ids == ("a,b", "plain")
    np.testing.assert_allclose(log.position, [[1, 2, 3], [4, 5, 6]])
    traj = tmp_path / "trajectory.csv"
    traj.write_text('t,x,y,z,vx,vy,vz,mode,note\n0,1,2,3,4,5,6,track,"x, y"\n')
    tr = metrics.read_trajectory(traj)
    np.testing.assert_allclose(tr.position, [[1, 2, 3]])


def test_judge_flight_log_take_off_and_after_goal() -> None:
    """Rows before mission time 0 (take-off) count for contact, not for path and time;
    contact after the goal is reported apart."""
    t = np.arange(-2.0, 8.0 + 1e-9, 0.1)
    pos = np.zeros((len(t), 3))
    climb = t < 0
    pos[climb, 2] = 2.0 + t[climb]  # climbs from z = 0 to 2 m before t = 0
    pos[~climb] = np.column_stack([t[~climb], np.zeros((~climb).sum()), np.full((~climb).sum(), 2)])
    pos[t > 5.0] = [5.0, 0.0, 2.0]  # holds at the goal
    vel = np.gradient(pos, t, axis=0)
    traj = TrajectoryLog(t, pos, vel)
    ot = t.copy()
    # obstacle 0 grazes the climb at t = -1.5 (z = 0.5); obstacle 1 drifts onto the goal later
    o0 = np.tile([0.3, 0.0, 0.5], (len(ot), 1))
    o1 = np.column_stack([np.full(len(ot), 5.0), 8.0 - ot, np.full(len(ot), 2.0)])
    obs = ObstacleLog(np.concatenate([ot, ot]), np.repeat([0, 1], len(ot)),
                      np.vstack([o0, o1]), np.array([0.4, 0.5]), ("low", "late"))
    j = metrics.judge_arrays(traj, obs, np.array([5.0, 0, 2.0]), 0.05, 0.0)
    assert j.reached_goal and j.contact and j.contact_id == "low" and not j.success
    assert j.contact_t_s < 0.0
    assert j.flight_time_s == pytest.approx(5.0, abs=1e-9)  # from t = 0 to the goal
    assert j.path_length_m == pytest.approx(5.0, abs=1e-9)  # the climb is not counted
    assert j.contact_after_goal  # "late" reaches the hovering vehicle at t ~ 7.5 s
