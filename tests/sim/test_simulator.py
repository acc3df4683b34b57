"""Simulator mechanics with dummy planners; planner registry; `vosc simulate` exit codes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from vosc_mission import planners
from vosc_mission.cli import app
from vosc_mission.core.plant import point_mass_step
from vosc_mission.core.types import Obstacles, PlanDecision
from vosc_mission.mission import parse_mission
from vosc_mission.plots import find_run_files, modes_at
from vosc_mission.service.step import PlanOutcome, StepState, compute_setpoint, step_limits
from vosc_mission.sim import metrics
from vosc_mission.sim.simulator import (
    OBSTACLES_HEADER,
    PLANT_LAG_S,
    SimulationError,
    run_simulation,
    time_budget,
)

REQUIRED_SUMMARY = (
    "success", "reached_goal", "contact", "min_clearance_m", "path_length_m", "flight_time_s",
    "max_speed_mps", "max_accel_mps2", "jerk_rms", "replans", "plan_ms_p50", "plan_ms_p99",
    "planner", "seed", "mission", "steps",
)


def mission_text(
    route: str = "[[0, 0, 0], [20, 0, 0]]",
    obstacles: str = "",
    vehicle: str = "{max_speed: 5.0, max_accel: 5.0, body_radius: 0.0, sensing_range: 15.0}",
    extra: str = "",
) -> str:
    text = f"name: test-mission\nframe: local_enu\nvehicle: {vehicle}\nroute: {route}\n"
    if obstacles:
        text += f"obstacles: {obstacles}\n"
    return text + extra


def mission(**kw):
    return parse_mission(mission_text(**kw), source="<test>")


# ----------------------------------------------------------------- dummy planners


class ToGoalPlanner:
    """Straight at the goal at `speed`, slowing down near it (no avoidance)."""

    name = "to-goal"

    def __init__(self, route, limits, params, speed: float | None = None) -> None:
        self.goal = np.asarray(route[-1], float)
        self.speed = limits.max_speed if speed is None else speed

    def plan(self, t, position, velocity, obstacles):
        d = self.goal - position
        n = float(np.linalg.norm(d))
        return PlanDecision(velocity=d / n * min(self.speed, 2.0 * n) if n > 0 else np.zeros(3))


class HoverPlanner:
    """Commands zero velocity; records what it was given."""

    name = "hover"

    def __init__(self, route=None, limits=None, params=None) -> None:
        self.seen: list[Obstacles] = []
        self.times: list[float] = []

    def plan(self, t, position, velocity, obstacles):
        self.seen.append(obstacles)
        self.times.append(t)
        return PlanDecision(velocity=np.zeros(3), mode="hover")


class ConstantPlanner:
    name = "constant"

    def __init__(self, velocity, goal_reached: bool = False) -> None:
        self.velocity = np.asarray(velocity, float)
        self.goal_reached = goal_reached

    def plan(self, t, position, velocity, obstacles):
        return PlanDecision(velocity=self.velocity.copy(), goal_reached=self.goal_reached)


# ----------------------------------------------------------------- mechanics


def test_straight_line_path_length_and_goal(tmp_path: Path) -> None:
    m = mission(route="[[1, 2, 3], [13, 18, 3]]")
    s = run_simulation(m, ToGoalPlanner(m.route, m.vehicle, m.planner), out_dir=tmp_path)
    traj = metrics.read_trajectory(tmp_path / "trajectory.csv")
    start, goal = m.route[0], m.route[-1]
    end = traj.position[-1]
    assert s.success and s.reached_goal and not s.contact and s.end_reason == "goal"
    assert np.linalg.norm(end - goal) <= m.planner.goal_tolerance
    # collinear motion: path length is exactly the distance from start to end
    assert s.path_length_m == pytest.approx(np.linalg.norm(end - start), abs=1e-6)
    assert s.path_length_m == pytest.approx(20.0 - s.final_distance_m, abs=1e-6)
    # every sample on the segment start-goal
    u = (goal - start) / np.linalg.norm(goal - start)
    off = (traj.position - start) - np.outer((traj.position - start) @ u, u)
    assert np.abs(off).max() < 1e-5
    assert s.min_clearance_m is None and s.obstacles == 0
    assert s.max_speed_mps <= m.vehicle.max_speed + 1e-9
    assert s.max_accel_mps2 <= m.vehicle.max_accel + 1e-9


def test_trajectory_is_the_plant_driven_by_the_logged_commands(tmp_path: Path) -> None:
    m = mission()
    run_simulation(m, ToGoalPlanner(m.route, m.vehicle, m.planner, speed=3.0), out_dir=tmp_path,
                   rate_hz=40.0)
    data = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1, usecols=range(10))
    p, v, cmd = data[0, 1:4], data[0, 4:7], data[:, 7:10]
    for k in range(1, len(data)):
        p, v, _ = point_mass_step(p, v, cmd[k - 1], 1 / 40.0, m.vehicle.max_accel, PLANT_LAG_S)
        np.testing.assert_allclose(data[k, 1:7], np.concatenate([p, v]), atol=1e-5)
        p, v = data[k, 1:4], data[k, 4:7]


@pytest.mark.parametrize("rate", [10.0, 50.0])
def test_csv_headers_rows_and_true_obstacle_positions(tmp_path: Path, rate: float) -> None:
    m = mission(obstacles="[{id: a, position: [10, 3, 0], velocity: [0, -0.5, 0.2], radius: 1.0},"
                          " {id: b, position: [5, -6, 1], radius: 0.5}]")
    s = run_simulation(m, ToGoalPlanner(m.route, m.vehicle, m.planner), out_dir=tmp_path,
                       rate_hz=rate)
    lines = (tmp_path / "trajectory.csv").read_text().splitlines()
    assert lines[0].split(",")[:7] == ["t", "x", "y", "z", "vx", "vy", "vz"]
    assert len(lines) - 1 == s.steps
    traj = metrics.read_trajectory(tmp_path / "trajectory.csv")
    np.testing.assert_allclose(traj.t, np.arange(s.steps) / rate, atol=1e-6)
    np.testing.assert_allclose(traj.position[0], m.route[0])

    obs_lines = (tmp_path / "obstacles.csv").read_text().splitlines()
    assert obs_lines[0] == OBSTACLES_HEADER == "t,id,x,y,z,radius"
    assert len(obs_lines) - 1 == s.steps * 2
    log = metrics.read_obstacles(tmp_path / "obstacles.csv")
    world = m.world()
    grid, valid = log.on_grid(traj.t)
    assert valid.all()
    truth = np.stack([world.at(t).position for t in traj.t])
    order = [log.ids.index(i) for i in world.ids]
    np.testing.assert_allclose(grid[:, order], truth, atol=1e-5)
    np.testing.assert_allclose(log.radius[order], world.radius)

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(REQUIRED_SUMMARY) <= set(summary)
    assert summary == json.loads(json.dumps(s.to_dict()))
    assert summary["steps"] == s.steps and summary["mission"] == "test-mission"


def test_judge_of_written_files_agrees_with_summary(tmp_path: Path) -> None:
    m = mission(obstacles="[{id: a, position: [10, 1.5, 0], velocity: [0, -0.2, 0], radius: 1.0}]")
    s = run_simulation(m, ToGoalPlanner(m.route, m.vehicle, m.planner), out_dir=tmp_path)
    j = metrics.judge_run(tmp_path / "trajectory.csv", tmp_path / "obstacles.csv", m)
    assert s.contact and j.contact  # the straight line runs into it
    assert j.success == s.success and j.reached_goal == s.reached_goal
    assert j.min_clearance_m == pytest.approx(s.min_clearance_m, abs=1e-4)
    assert j.contact_t_s == pytest.approx(s.contact_t_s, abs=1e-4)
    assert j.path_length_m == pytest.approx(s.path_length_m, abs=1e-4)
    assert j.flight_time_s == pytest.approx(s.flight_time_s, abs=1e-6)
    assert j.min_clearance_id == s.min_clearance_id == j.contact_id == s.contact_id == "a"


# A hovering vehicle at the origin; an obstacle crossing along y at 100 m/s. At 10 Hz it
# is 5 m away at both samples (t = 0 and 0.1 s) and passes through x_offset at t = 0.05 s.
FAST = "[{{id: fast, position: [{x}, -5, 0], velocity: [0, 100, 0], radius: 0.5}}]"


def _hover_run(x_offset: float, body: float):
    veh = f"{{max_speed: 5.0, max_accel: 5.0, body_radius: {body}, sensing_range: 15.0}}"
    m = mission(route="[[0, 0, 0], [10, 0, 0]]", obstacles=FAST.format(x=x_offset), vehicle=veh)
    return m, run_simulation(m, HoverPlanner(), rate_hz=10.0)


def test_contact_between_samples_is_detected() -> None:
    m, s = _hover_run(0.0, 0.0)
    # the samples alone would not see it: 5 m at t = 0 and t = 0.1 s
    world = m.world()
    assert np.linalg.norm(world.at(0.0).position[0]) == pytest.approx(5.0)
    assert np.linalg.norm(world.at(0.1).position[0]) == pytest.approx(5.0)
    assert s.contact and not s.success
    assert s.min_clearance_m == pytest.approx(-0.5, abs=1e-9)  # centre passes through
    assert s.min_clearance_t_s == pytest.approx(0.05, abs=1e-9)
    assert s.contact_t_s == pytest.approx(0.045, abs=1e-9)  # |y| = 0.5 m at -5 + 100 t
    assert s.min_clearance_id == s.contact_id == "fast"


@pytest.mark.parametrize(("offset", "body", "clearance"), [(0.6, 0.0, 0.1), (0.6, 0.2, -0.1)])
def test_near_miss_between_samples_exact(offset: float, body: float, clearance: float) -> None:
    _, s = _hover_run(offset, body)
    assert s.min_clearance_m == pytest.approx(clearance, abs=1e-9)
    assert s.contact == (clearance < 0)


def test_time_out_budget_and_progress() -> None:
    m = mission()
    calls: list[float] = []
    s = run_simulation(m, HoverPlanner(), rate_hz=20.0, progress=calls.append)
    budget = time_budget(m)
    assert budget == pytest.approx(3.0 * 20.0 / 5.0 + 30.0)
    assert s.end_reason == "timeout" and not s.reached_goal and not s.success
    assert s.steps == math.ceil(budget * 20.0) + 1
    assert s.flight_time_s == pytest.approx((s.steps - 1) / 20.0)
    assert s.flight_time_s >= budget
    assert calls[-1] == 1.0 and calls == sorted(calls) and all(0 <= c <= 1 for c in calls)
    assert len(calls) > 10


def test_cruise_speed_sets_the_budget() -> None:
    m = mission(extra="planner: {cruise_speed: 2.0}\n")
    assert time_budget(m) == pytest.approx(3.0 * 20.0 / 2.0 + 30.0)


def test_sensing_limited_to_range() -> None:
    veh = "{max_speed: 5.0, max_accel: 5.0, body_radius: 0.0, sensing_range: 5.0}"
    m = mission(vehicle=veh, obstacles="[{id: near, position: [0, 3, 0], radius: 0.5},"
                " {id: far, position: [0, -8, 0], velocity: [0, 0.5, 0], radius: 0.5}]")
    hover = HoverPlanner()
    run_simulation(m, hover, rate_hz=10.0)
    world = m.world()
    for t, seen in zip(hover.times, hover.seen, strict=True):
        truth = world.at(t)
        expect = {i for i, p in zip(truth.ids, truth.position, strict=True)
                  if np.linalg.norm(p) <= 5.0}
        assert set(seen.ids) == expect
        assert seen.covariance is None
    seen_far = [t for t, s in zip(hover.times, hover.seen, strict=True) if "far" in s.ids]
    assert seen_far and seen_far[0] == pytest.approx(6.0, abs=0.11)  # y = -8 + 0.5 t = -5


def _noisy_residuals(seed: int, noise: float = 0.5):
    m = mission(obstacles="[{id: a, position: [0, 3, 0], radius: 0.5}]",
                extra=f"perception: {{position_noise: {noise}}}\n")
    hover = HoverPlanner()
    run_simulation(m, hover, rate_hz=50.0, seed=seed)
    res = np.array([s.position[0] - [0.0, 3.0, 0.0] for s in hover.seen])
    return res, hover.seen


def test_perception_noise_and_matching_covariance() -> None:
    res, seen = _noisy_residuals(seed=1)
    assert res.shape[0] > 1000
    assert np.std(res) == pytest.approx(0.5, rel=0.05)
    assert np.abs(res.mean(axis=0)).max() < 0.05
    for s in seen[:50]:
        np.testing.assert_allclose(s.covariance, [0.25 * np.eye(3)])
    again, _ = _noisy_residuals(seed=1)
    np.testing.assert_array_equal(res, again)  # seeded: reproducible
    other, _ = _noisy_residuals(seed=2)
    assert not np.allclose(res, other)


def test_commands_above_max_speed_are_clipped() -> None:
    m = mission()
    s = run_simulation(m, ConstantPlanner([10.0, 0.0, 0.0]))
    assert s.max_speed_mps <= m.vehicle.max_speed + 1e-9
    assert s.cmd_clipped == s.steps


def test_non_finite_command_is_an_error() -> None:
    with pytest.raises(SimulationError, match="non-finite"):
        run_simulation(mission(), ConstantPlanner([np.nan, 0.0, 0.0]))


def test_planner_stopping_off_the_goal_is_not_success() -> None:
    s = run_simulation(mission(), ConstantPlanner([0.0, 0.0, 0.0], goal_reached=True))
    assert s.end_reason == "planner_done" and s.steps == 1
    assert not s.reached_goal and not s.success


def test_bad_rate_refused() -> None:
    for rate in (0.0, -5.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="rate_hz"):
            run_simulation(mission(), HoverPlanner(), rate_hz=rate)


# ----------------------------------------------------------------- registry


def test_registry_names_and_unknown() -> None:
    assert planners.PLANNER_NAMES == ("vosc", "bspline", "dwa", "orca")
    with pytest.raises(ValueError, match="'nope'"):
        planners.make_planner("nope", mission())


def test_orca_without_rvo23d_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    real = planners.importlib.util.find_spec
    monkeypatch.setattr(planners.importlib.util, "find_spec",
                        lambda name, *a: None if name == "rvo23d" else real(name, *a))
    with pytest.raises(planners.PlannerUnavailable, match=r"rvo23d.*pip install"):
        planners.make_planner("orca", mission())
    assert not planners.is_available("orca")


# ----------------------------------------------------------------- CLI


@pytest.fixture
def fake_planners(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(planners._REGISTRY, "to-goal", (__name__, "ToGoalPlanner", None))
    monkeypatch.setitem(planners._REGISTRY, "hover", (__name__, "HoverPlanner", None))


def _write(tmp_path: Path, text: str, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_cli_goal_reached_exit_0(tmp_path: Path, fake_planners: None) -> None:
    path = _write(tmp_path, mission_text())
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["simulate", str(path), "--planner", "to-goal",
                                      "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1 and "OK" in result.stdout
    assert result.stderr == ""
    for f in ("trajectory.csv", "obstacles.csv", "summary.json"):
        assert (out / f).is_file()
    assert json.loads((out / "summary.json").read_text())["success"] is True


def test_cli_failure_exit_3(tmp_path: Path, fake_planners: None) -> None:
    path = _write(tmp_path, mission_text())
    result = CliRunner().invoke(app, ["simulate", str(path), "-p", "hover", "-q", "--rate", "10"])
    assert result.exit_code == 3, result.output
    assert "FAILED" in result.stdout and "time-out" in result.stdout


def test_cli_contact_exit_3(tmp_path: Path, fake_planners: None) -> None:
    path = _write(tmp_path, mission_text(
        obstacles="[{id: a, position: [10, 0.5, 0], radius: 1.0, velocity: [0, 0, 0.1]}]"))
    result = CliRunner().invoke(app, ["simulate", str(path), "-p", "to-goal", "-q"])
    assert result.exit_code == 3, result.output
    assert "contact" in result.stdout


@pytest.mark.parametrize(
    ("content", "args", "needle"),
    [
        ("name: x\nframe: local_enu\n", [], "m.yaml"),  # missing fields
        (b"\x00\xff\xfe binary", [], "m.yaml"),
        (None, ["--planner", "nope"], "nope"),
        (None, ["--rate", "0"], "--rate"),
        (None, ["--seed", "-1"], "seed"),
        (None, ["--out", "FILE"], "--out"),
    ],
)
def test_cli_bad_input_exit_2_one_line(tmp_path: Path, content, args, needle) -> None:
    path = tmp_path / "m.yaml"
    if content is None:
        path.write_text(mission_text(extra="random_obstacles: {count: 2, bounds: {min: [0, -5, -5],"
                                           " max: [20, 5, 5]}, radius: 0.4, speed: [0.2, 1.0]}\n"))
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    args = [str(blocker / "sub") if a == "FILE" else a for a in args]
    result = CliRunner().invoke(app, ["simulate", str(path), "-q", *args])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert result.stderr.count("\n") == 1 and needle in result.stderr
    assert result.stdout == ""


def test_cli_subprocess_bad_mission_exit_2_no_traceback(tmp_path: Path) -> None:
    path = _write(tmp_path, mission_text(route="[[0, 0, 0]]"))
    proc = subprocess.run(
        [sys.executable, "-m", "vosc_mission.cli", "simulate", str(path), "--out",
         str(tmp_path / "run")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert "route" in proc.stderr and str(path) in proc.stderr
    assert not (tmp_path / "run").exists()  # refused before anything runs


def test_cli_plot_writes_pngs(tmp_path: Path, fake_planners: None) -> None:
    path = _write(tmp_path, mission_text(
        obstacles="[{id: a, position: [10, 3, 0], radius: 1.0, velocity: [0, -0.3, 0]}]"))
    out = tmp_path / "run"
    runner = CliRunner()
    assert runner.invoke(app, ["simulate", str(path), "-p", "to-goal", "-o", str(out), "-q"]
                         ).exit_code in (0, 3)
    result = runner.invoke(app, ["plot", str(out), "--mission", str(path)])
    assert result.exit_code == 0, result.output
    for name in ("trajectory_3d.png", "velocity.png"):
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    # flight-log layout: DIR/vehicle/ holds the mock's ground truth (no mode column), DIR the
    # service's own log; the ground truth is plotted, the service's modes shade it
    log = tmp_path / "flight"
    (log / "vehicle").mkdir(parents=True)
    sim_traj = (out / "trajectory.csv").read_text().splitlines()
    (log / "vehicle" / "trajectory.csv").write_text(
        "\n".join(",".join(r.split(",")[:7]) for r in sim_traj) + "\n")
    (log / "vehicle" / "obstacles.csv").write_text((out / "obstacles.csv").read_text())
    (log / "trajectory.csv").write_text("\n".join(sim_traj) + "\n")
    (log / "obstacles.csv").write_text("t,id,x,y,z,radius\n")
    assert find_run_files(log) == (log / "vehicle" / "trajectory.csv",
                                   log / "vehicle" / "obstacles.csv")
    assert runner.invoke(app, ["plot", str(log)]).exit_code == 0
    assert (log / "trajectory_3d.png").is_file() and (log / "velocity.png").is_file()
    # obstacles beside the trajectory first, else in the other directory
    (log / "vehicle" / "obstacles.csv").unlink()
    assert find_run_files(log) == (log / "vehicle" / "trajectory.csv", log / "obstacles.csv")
    (log / "vehicle" / "trajectory.csv").unlink()
    assert find_run_files(log) == (log / "trajectory.csv", log / "obstacles.csv")


def test_modes_at_maps_the_latest_mode() -> None:
    log = (np.array([0.0, 1.0, 2.0]), np.array(["track", "avoid", "track"]))
    got = modes_at(np.array([-1.0, 0.5, 1.0, 1.99, 5.0]), log)
    assert got.tolist() == ["track", "track", "avoid", "avoid", "track"]
    assert modes_at(np.array([1.0]), None) is None


def test_cli_plot_bad_dir_exit_2(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["plot", str(tmp_path)])
    assert result.exit_code == 2
    assert "trajectory.csv" in result.stderr and "Traceback" not in result.output


def test_geofence_violation_reported(tmp_path: Path) -> None:
    fence = "geofence: {min: [-1, -1, -1], max: [25, 1, 1]}\n"
    s = run_simulation(mission(extra=fence), ConstantPlanner([0.0, 0.0, 1.0]), rate_hz=10.0,
                       out_dir=tmp_path)
    z = metrics.read_trajectory(tmp_path / "trajectory.csv").position[:, 2]
    assert s.geofence_violation_m == pytest.approx(z.max() - 1.0, abs=1e-5)
    # the setpoint step (as in the service) holds the climb at the fence: the plant's lag
    # overshoots it by millimetres, where the planner alone would climb on for ever
    assert 0.0 < s.geofence_violation_m < 0.05
    free = run_simulation(mission(), ConstantPlanner([0.0, 0.0, 1.0]), rate_hz=10.0)
    assert metrics.box_violation(np.zeros((1, 3)) + [0, 0, free.path_length_m],
                                 np.array([-1.0, -1, -1]), np.array([25.0, 1, 1])) > 10.0
    inside = run_simulation(mission(extra=fence), HoverPlanner(), rate_hz=10.0)
    assert inside.geofence_violation_m == 0.0
    assert run_simulation(mission(), HoverPlanner(), rate_hz=10.0).geofence_violation_m is None


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.tuples(st.floats(2, 18), st.floats(-6, 6), st.floats(-3, 3),
                       st.floats(-8, 8), st.floats(-8, 8), st.floats(-2, 2),
                       st.floats(0.2, 2.0)), min_size=1, max_size=4),
)
def test_clearance_matches_the_continuous_motion(obs) -> None:
    """Sim clearance = minimum over the true continuous motion (dense check). Inside a step
    the vehicle moves with constant acceleration a; the sim interpolates linearly, which
    is off by at most a dt^2 / 8 (1.6 mm at 20 Hz and 5 m/s^2)."""
    from vosc_mission.core.world import World

    m = mission()
    world = World.free([f"o{i}" for i in range(len(obs))], [o[:3] for o in obs],
                       [o[3:6] for o in obs], [o[6] for o in obs])
    rate = 20.0
    s = run_simulation(m, ToGoalPlanner(m.route, m.vehicle, m.planner), rate_hz=rate,
                       world=world, out_dir=None)
    # replay the plant, sampled densely inside each step (free-flying obstacles: linear)
    planner = ToGoalPlanner(m.route, m.vehicle, m.planner)
    p, v = np.asarray(m.route[0], float), np.zeros(3)
    dt, n_sub = 1 / rate, 101
    taus = np.linspace(0.0, dt, n_sub)
    times, points = [], []
    state, shaping = StepState(), step_limits(m)
    for k in range(s.steps):
        out = PlanOutcome(planner.plan(k * dt, p, v, None), 0.0)
        sp = compute_setpoint(state, shaping, position=p, velocity=v, in_air=True,
                              outcome=out, dt=dt, send_dt=dt)
        cmd, state = sp.command, sp.state
        p1, v1, a = point_mass_step(p, v, cmd, dt, m.vehicle.max_accel, PLANT_LAG_S)
        sub = taus if k < s.steps - 1 else taus[:1]
        times.append(k * dt + sub)
        points.append(p + np.outer(sub, v) + 0.5 * np.outer(sub**2, a))
        p, v = p1, v1
    t_all, q_all = np.concatenate(times), np.vstack(points)
    o_all = world.position[None] + t_all[:, None, None] * world.velocity[None]
    gaps = np.linalg.norm(o_all - q_all[:, None, :], axis=-1) - world.radius[None]
    best = float(gaps.min())
    # dense sampling overestimates the minimum by at most relative speed x spacing / 2
    rel_speed = m.vehicle.max_speed + float(np.linalg.norm(world.velocity, axis=1).max())
    slack = rel_speed * dt / (n_sub - 1) / 2
    chord = m.vehicle.max_accel * dt**2 / 8 + 1e-9
    assert best - slack - chord <= s.min_clearance_m <= best + chord
    assert s.contact == (s.min_clearance_m < 0)
