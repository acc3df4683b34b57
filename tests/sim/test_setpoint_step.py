"""The setpoint step (service.step) that `vosc simulate` and `vosc fly-mission` share:
known answers for its rules, and the service and the simulator sending the same
commands for the same inputs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import vosc_mission.sim.simulator as simulator
from vosc_mission.core.types import PlanDecision
from vosc_mission.envelope import Envelope
from vosc_mission.mission import parse_mission
from vosc_mission.planners import make_planner
from vosc_mission.service.config import ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService
from vosc_mission.service.step import (
    FLOOR_MARGIN_M,
    FLOOR_RETURN_GAIN,
    FLOOR_RETURN_MPS,
    MAX_LATE_DECISIONS,
    MAX_PLANNER_FAILURES,
    PlanOutcome,
    StepLimits,
    StepState,
    compute_setpoint,
    keep_in_box,
)

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
LIM = StepLimits(max_speed=5.0, max_accel=4.0, period=0.02)
ZERO = np.zeros(3)


def _go(v, plan_s=0.0, mode="track") -> PlanOutcome:
    return PlanOutcome(PlanDecision(np.asarray(v, float), mode=mode), plan_s)


def _step(state, outcome, limits=LIM, dt=0.02, in_air=True, position=ZERO, brake=None):
    return compute_setpoint(state, limits, position=np.asarray(position, float),
                            velocity=ZERO, in_air=in_air, outcome=outcome, dt=dt, send_dt=dt,
                            brake=brake)


def test_speed_clamp_then_acceleration_limit_against_the_last_command() -> None:
    sp = _step(StepState(), _go([10.0, 0.0, 0.0]))
    assert sp.clipped and sp.reason is None and sp.mode == "track"
    np.testing.assert_allclose(sp.command, [4.0 * 0.02, 0.0, 0.0])  # from rest: a dt
    np.testing.assert_array_equal(sp.planner_velocity, [10.0, 0.0, 0.0])
    state = sp.state
    for _ in range(200):
        sp = _step(state, _go([10.0, 0.0, 0.0]))
        assert np.linalg.norm(sp.command - state.command) <= 4.0 * 0.02 + 1e-12
        state = sp.state
    np.testing.assert_allclose(sp.command, [5.0, 0.0, 0.0])  # max_speed, not 10


def test_failures_brake_and_too_many_in_a_row_are_fatal() -> None:
    state = StepState()
    for i in range(1, MAX_PLANNER_FAILURES + 1):
        sp = _step(state, PlanOutcome(None, 0.0, "ValueError: boom"))
        assert sp.mode == "brake_planner_error" and sp.brake
        np.testing.assert_array_equal(sp.command, ZERO)
        assert sp.events == (("planner_error", {"error": "ValueError: boom"}),)
        assert (sp.fatal is None) == (i < MAX_PLANNER_FAILURES)
        state = sp.state
    assert sp.fatal_kind == "planner" and "boom" in sp.fatal
    assert _step(state, _go([1.0, 0, 0])).state.failures == 0  # one good decision resets


def test_late_decisions_brake_only_with_a_period() -> None:
    state = StepState()
    for i in range(1, MAX_LATE_DECISIONS + 1):
        sp = _step(state, _go([1.0, 0, 0], plan_s=0.03))
        assert sp.mode == "brake_late" and sp.decision is not None
        assert (sp.fatal is None) == (i < MAX_LATE_DECISIONS)
        state = sp.state
    assert sp.fatal_kind == "late"
    lock_step = StepLimits(max_speed=5.0, max_accel=4.0, period=None)
    assert _step(StepState(), _go([1.0, 0, 0], plan_s=10.0), lock_step).reason is None


def test_a_decision_late_by_less_than_the_planned_latency_is_flown_and_counted() -> None:
    lim = StepLimits(max_speed=5.0, max_accel=100.0, period=0.02, late_flown=0.1)
    sp = _step(StepState(), _go([1.0, 0, 0], plan_s=0.05), lim)
    assert sp.reason is None and sp.mode != "brake_late"
    np.testing.assert_allclose(sp.command, [1.0, 0, 0])
    assert sp.events == (("late_decision", {"plan_ms": 50.0, "flown": True}),)
    assert sp.state.late == 1  # still counts towards MAX_LATE_DECISIONS
    sp = _step(sp.state, _go([1.0, 0, 0], plan_s=0.15), lim)
    assert sp.mode == "brake_late" and sp.state.late == 2
    np.testing.assert_array_equal(sp.command, ZERO)
    assert sp.events == (("late_decision", {"plan_ms": 150.0, "flown": False}),)


def test_the_service_flies_late_decisions_within_the_planners_latency() -> None:
    from vosc_mission.mission import load_mission
    from vosc_mission.service.step import step_limits

    mission = load_mission(Path(__file__).resolve().parents[2] / "missions" / "cases"
                           / "head_on.yaml")
    assert step_limits(mission, period=0.02).late_flown == mission.planner.avoid.latency


def test_ground_start_lifts_off_and_the_box_scales_keeping_direction() -> None:
    sp = _step(StepState(command=np.array([2.0, 0, 0])), _go([2.0, 0, 0]), in_air=False)
    dv = np.array([-2.0, 0.0, 0.6])  # towards straight up at 0.6 m/s, max_accel dt of it
    np.testing.assert_allclose(sp.command, [2.0, 0, 0] + dv * (4.0 * 0.02 / np.linalg.norm(dv)))
    box = StepLimits(5.0, 100.0, Envelope(horizontal_speed=2.0, up_speed=1.0, down_speed=1.0))
    sp = _step(StepState(), _go([4.0, 0.0, 4.0]), box)
    np.testing.assert_allclose(sp.command, [1.0, 0.0, 1.0])


def test_geofence_limits_the_speed_towards_the_wall_and_a_breach_is_fatal() -> None:
    fence = (np.array([-10.0, -10, 0]), np.array([10.0, 10, 10]))
    lim = StepLimits(5.0, 100.0, geofence=fence)
    near = _step(StepState(command=np.array([5.0, 0, 0])), _go([5.0, 0, 0]), lim,
                 position=[9.99, 0, 5])
    assert near.command[0] == pytest.approx(math.sqrt(100.0 * 0.01)) and near.fatal is None
    out = _step(StepState(), _go([0.0, 0, 0]), lim, position=[12.0, 0, 5])
    assert out.fatal_kind == "geofence" and "2.0 m" in out.fatal


def test_the_body_keeps_clear_of_the_fence_and_further_from_its_floor() -> None:
    """Fence floor at 0 m, body radius 0.2 m: the centre is kept above 0.2 + the floor
    margin (no descent there, a limited one above), and 0.2 m inside every wall."""
    fence = (np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 3.0]))
    lo, hi = keep_in_box(fence, 0.2)
    np.testing.assert_allclose(lo, [0.2, 0.2, 0.2 + FLOOR_MARGIN_M])
    np.testing.assert_allclose(hi, [9.8, 9.8, 2.8])
    lim = StepLimits(2.0, 4.0, geofence=fence, keep_in=(lo, hi))
    floor = 0.2 + FLOOR_MARGIN_M
    at = _step(StepState(command=np.array([0.0, 0, -1.0])), _go([0.0, 0, -1.0]), lim,
               position=[5.0, 5.0, floor])
    assert at.command[2] == pytest.approx(0.0) and at.fatal is None
    above = _step(StepState(command=np.array([0.0, 0, -1.0])), _go([0.0, 0, -1.0]), lim,
                  position=[5.0, 5.0, floor + 0.1])
    assert above.command[2] == pytest.approx(-math.sqrt(4.0 * 0.1))
    wall = _step(StepState(command=np.array([1.0, 0, 0])), _go([1.0, 0, 0]), lim,
                 position=[9.8, 5.0, 1.5])
    assert wall.command[0] == pytest.approx(0.0)
    # a fence too low for the margin keeps the middle of that axis
    lo, hi = keep_in_box((np.zeros(3), np.array([10.0, 10.0, 0.5])), 0.2)
    assert lo[2] == hi[2] == pytest.approx(0.25)


def test_a_range_height_holds_the_floor_where_the_estimate_would_not() -> None:
    """The estimate says 0.3 m above the keep-in floor, the range sensor 0.2 m below it:
    the floor is kept by the range (a climb back, no descent), the breach rule stays on
    the estimate."""
    fence = (np.array([0.0, 0.0, 0.0]), np.array([10.0, 10.0, 3.0]))
    lim = StepLimits(2.0, 4.0, geofence=fence, keep_in=keep_in_box(fence, 0.2))
    floor = 0.2 + FLOOR_MARGIN_M
    est = np.array([5.0, 5.0, floor + 0.3])
    down = _go([0.0, 0, -1.0])
    by_estimate = _step(StepState(command=np.array([0.0, 0, -1.0])), down, lim, position=est)
    assert by_estimate.command[2] == pytest.approx(-1.0)
    by_range = compute_setpoint(StepState(command=np.array([0.0, 0, -1.0])), lim, position=est,
                                velocity=ZERO, in_air=True, outcome=down, dt=0.02, send_dt=0.02,
                                fence_position=est - [0.0, 0.0, 0.5])
    assert by_range.command[2] == pytest.approx(FLOOR_RETURN_GAIN * 0.2)
    assert by_range.fatal is None
    # 0.3 m under the kept floor by the range: climbing back at 0.3 m/s, whatever was asked
    under = compute_setpoint(StepState(command=np.array([0.0, 0, -1.0])), lim, position=est,
                             velocity=ZERO, in_air=True, outcome=down, dt=0.02, send_dt=0.02,
                             fence_position=np.array([5.0, 5.0, floor - 0.3]))
    assert under.command[2] == pytest.approx(FLOOR_RETURN_GAIN * 0.3)
    deep = compute_setpoint(StepState(), lim, position=est, velocity=ZERO, in_air=True,
                            outcome=down, dt=0.02, send_dt=0.02,
                            fence_position=np.array([5.0, 5.0, floor - 2.0]))
    assert deep.command[2] == pytest.approx(FLOOR_RETURN_MPS)
    # flying at max_speed when under it: the horizontal gives way to the climb-back
    fast = _go([2.0, 0, 0])
    climb = compute_setpoint(StepState(command=np.array([2.0, 0, 0])), lim, position=est,
                             velocity=np.array([2.0, 0, 0]), in_air=True, outcome=fast,
                             dt=0.02, send_dt=0.02,
                             fence_position=np.array([5.0, 5.0, floor - 2.0]))
    assert climb.command[2] == pytest.approx(FLOOR_RETURN_MPS)
    assert float(np.linalg.norm(climb.command)) == pytest.approx(2.0)


class _Recorder:
    """A planner wrapper: fails now and then (a few steps in a row) and records every
    input and answer, so the same decisions can be handed to the service afterwards."""

    name = "recorder"

    def __init__(self, inner) -> None:
        self.inner = inner
        self.calls: list[tuple[float, np.ndarray, np.ndarray, object]] = []

    def plan(self, t, position, velocity, obstacles):
        k = len(self.calls)
        if k % 97 in (40, 41, 42):
            self.calls.append((t, position.copy(), velocity.copy(), None))
            raise RuntimeError(f"scripted failure {k}")
        d = self.inner.plan(t, position, velocity, obstacles)
        if k % 97 == 60:  # an impossible jump: the step must limit it
            d = PlanDecision(d.velocity * 3.0 + 1.0, mode=d.mode, threats=d.threats)
        self.calls.append((t, position.copy(), velocity.copy(), d))
        return d


class _Replay:
    """Answers the recorded decisions in order (raises where the recording failed)."""

    def __init__(self, calls) -> None:
        self.calls = iter(calls)

    def plan(self, t, position, velocity, obstacles):
        _, _, _, d = next(self.calls)
        if d is None:
            raise RuntimeError("scripted failure")
        return d


def test_the_service_sends_what_the_simulator_flies(tmp_path: Path, monkeypatch) -> None:
    """One simulated flight of the head-on case (a geofence 1 m above and below the route), its planner failing
    and jumping now and then; the same decisions handed to the service's step (its
    limits, its state carried on at each send) give the same
    commands, bit for bit, and the same modes."""
    text = (MISSIONS / "cases" / "head_on.yaml").read_text()
    mission = parse_mission(text + "\ngeofence: {min: [-5, -50, 9], max: [110, 50, 11]}\n",
                            "head_on-fenced.yaml")
    rec = _Recorder(make_planner("vosc", mission))
    sent = []
    real = simulator.compute_setpoint

    def spy(*a, **kw):
        sp = real(*a, **kw)
        sent.append(sp)
        return sp

    monkeypatch.setattr(simulator, "compute_setpoint", spy)
    summary = simulator.run_simulation(mission, rec, rate_hz=50.0, mcap=False)
    assert summary.reached_goal and len(sent) == summary.steps == len(rec.calls)

    receiver = TrackReceiver("127.0.0.1", 0)
    cfg = ServiceConfig(connect_url="udpout://127.0.0.1:1", log_dir=tmp_path / "log",
                        rate_hz=50.0, accel_feedforward=False)
    service = FlightService(mission, cfg, _NoLink(), receiver, _Replay(rec.calls),
                            FlightLog(tmp_path / "log"))
    got = []
    for k, (t, pos, vel, _) in enumerate(rec.calls):
        # pulled sends (tracks answered early) may come closer than a period; the
        # acceleration limit still counts one period from the last send, as in lock step
        now = k * 0.75 * service.period
        outcome = simulator.plan_once(service.planner, t, pos, vel, None, lambda: 0.0)
        sp = service._step(t, pos, vel, True, outcome, now, now)
        service._step_state, service._last_send = sp.state, now  # what _send carries on
        got.append(sp)
    receiver.close()
    assert [s.mode for s in got] == [s.mode for s in sent]
    for a, b in zip(got, sent, strict=True):
        np.testing.assert_array_equal(a.command, b.command)
    modes = {s.mode for s in sent}
    assert "brake_planner_error" in modes and "avoid" in modes
    assert any(s.clipped for s in sent)
    shaped = [not np.array_equal(s.command, s.planner_velocity) for s in sent]
    assert sum(shaped) > 5  # the step did change commands on the way out


class _NoLink:
    """Just enough of a VehicleLink to build the service (nothing is flown)."""

    def emergency_brake(self) -> None:  # pragma: no cover - never called
        raise AssertionError

    emergency_hold = emergency_brake
