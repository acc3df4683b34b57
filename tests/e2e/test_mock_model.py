"""The mock's pure parts on simulated time: PX4 encodings, flight rules, faults, options, logs.

No sockets, no MAVSDK: fast, in the default suite.
"""

from __future__ import annotations

import csv
import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vosc_mission.vehicle.mock import flight, px4
from vosc_mission.vehicle.mock.config import ConfigError, build_parser, config_from_args
from vosc_mission.vehicle.mock.faults import Faults, validate_request
from vosc_mission.vehicle.mock.groundtruth import GroundTruthLog

DT = 0.01


def test_custom_mode_words_are_px4s() -> None:
    assert px4.OFFBOARD == 0x00060000
    assert px4.HOLD == 0x03040000
    assert px4.LAND == 0x06040000
    assert px4.TAKEOFF == 0x02040000
    assert px4.split_custom_mode(px4.HOLD) == (px4.MAIN_AUTO, px4.SUB_LOITER)


@given(st.one_of(st.integers(-(2**31), 2**31 - 1),  # and the NaN bit patterns, often
                 st.integers(0, 2**23 - 1).map(lambda m: 0x7F800001 + m - (m == 2**23 - 1)),
                 st.integers(0, 2**23 - 2).map(lambda m: -(2**23) + m)))
def test_int_params_travel_bytewise(value: int) -> None:
    """PX4 puts an INT32 parameter's bytes in the float field. Every value comes back
    exactly, except the bit patterns of a signalling NaN: a Python float (64 bits, as
    pymavlink packs it) quiets them, setting bit 22."""
    raw = px4.encode_param(value, px4.PARAM_INT32)
    bits = value & 0xFFFFFFFF
    signalling = (bits & 0x7F800000) == 0x7F800000 and bits & 0x3FFFFF and not bits & 0x400000
    want = struct.unpack("<i", struct.pack("<I", bits | 0x400000))[0] if signalling else value
    assert px4.decode_param(raw, px4.PARAM_INT32) == want


def test_float_params_are_plain_and_clamped() -> None:
    params = px4.Params({"MIS_TAKEOFF_ALT": 5.0})
    assert px4.encode_param(params["MIS_TAKEOFF_ALT"], px4.PARAM_REAL32) == 5.0
    assert params.set("MPC_Z_VEL_MAX_DN", 100.0) == 4.0
    with pytest.raises(ValueError):
        params.set("MPC_ACC_HOR", math.nan)
    with pytest.raises(KeyError):
        params.set("NOT_A_PARAM", 1.0)


def model(**kw) -> flight.FlightModel:
    return flight.FlightModel(position=np.zeros(3), params=px4.Params(kw.pop("params", {})), **kw)


def run(m: flight.FlightModel, t: float, seconds: float, setpoint=None) -> tuple[float, list]:
    events = []
    for _ in range(int(round(seconds / DT))):
        t += DT
        if setpoint is not None:
            m.receive_setpoint(setpoint(t))
        events += m.step(t, DT)
    return t, events


def velocity_sp(v) -> callable:
    nan3 = np.full(3, np.nan)
    return lambda t: flight.Setpoint(t, 0x09C7, nan3, np.asarray(v, float), nan3, 0.0, None)


def airborne(alt: float = 2.0, **kw) -> tuple[flight.FlightModel, float]:
    m = model(params={"MIS_TAKEOFF_ALT": alt, **kw.pop("params", {})}, **kw)
    assert m.arm(0.0)[0] == flight.ACCEPTED
    assert m.takeoff(0.0, math.nan, 0.0)[0] == flight.ACCEPTED
    t = 0.0
    while m.mode == px4.TAKEOFF and t < 30.0:
        t, _ = run(m, t, 0.1)
    t, _ = run(m, t, 1.0)  # settle in Hold
    return m, t


def test_arming_waits_for_health_and_obeys_refusal() -> None:
    m = model(healthy_at=1.0)
    assert m.arm(0.5)[0] == flight.TEMPORARILY_REJECTED and not m.armed
    assert m.arm(0.5, force=True)[0] == flight.ACCEPTED  # 21196 bypasses the checks
    m2 = model()
    m2.refuse_arm = True
    assert m2.arm(5.0)[0] == flight.DENIED and not m2.armed


def test_takeoff_reaches_the_altitude_then_holds() -> None:
    m, t = airborne(alt=3.0)
    assert m.mode == px4.HOLD and m.landed == px4.IN_AIR
    assert -m.position[2] == pytest.approx(3.0, abs=flight.TAKEOFF_TOLERANCE + 0.05)
    assert m.disarm(t)[0] == flight.DENIED  # not landed
    m2 = model()
    assert m2.takeoff(0.0, math.nan, 0.0)[0] == flight.DENIED  # disarmed
    m2.arm(0.0)
    assert m2.takeoff(0.0, 490.0, 488.0)[0] == flight.ACCEPTED  # param 7 is AMSL
    assert m2._target[2] == pytest.approx(-2.0)


def test_offboard_needs_a_fresh_setpoint() -> None:
    m, t = airborne()
    assert m.start_offboard(t)[0] == flight.DENIED  # none ever
    m.receive_setpoint(velocity_sp([0, 0, 0])(t))
    assert m.start_offboard(t + 1.5)[0] == flight.DENIED  # stale
    m.params.set("COM_RCL_EXCEPT", 0)  # no RC on the mock: offboard not excepted
    assert m.start_offboard(t + 0.5)[0] == flight.DENIED
    m.params.set("COM_RCL_EXCEPT", 4)
    assert m.start_offboard(t + 0.5)[0] == flight.ACCEPTED
    assert m.offboard_started_at == t + 0.5


def test_velocity_lag_and_acceleration_bound() -> None:
    m, t = airborne(lag=0.2, params={"MPC_ACC_HOR": 3.0})
    sp = velocity_sp([10.0, 0.0, 0.0])
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    speeds = []
    for _ in range(400):
        t += DT
        m.receive_setpoint(sp(t))
        m.step(t, DT)
        speeds.append(m.velocity[0])
    accel = np.diff(speeds) / DT
    assert accel.max() <= 3.0 + 1e-9  # MPC_ACC_HOR bounds the acceleration
    assert speeds[-1] == pytest.approx(10.0, abs=0.05)
    # Below the acceleration limit the response is first order with time constant `lag`.
    m2, t2 = airborne(lag=0.2)
    m2.receive_setpoint(velocity_sp([0.3, 0, 0])(t2))
    m2.start_offboard(t2)
    t2, _ = run(m2, t2, 0.2, velocity_sp([0.3, 0, 0]))
    assert m2.velocity[0] == pytest.approx(0.3 * (1 - math.exp(-1)), abs=0.01)


def test_speed_limits_come_from_the_params() -> None:
    m, t = airborne(alt=10.0, params={"MPC_XY_VEL_MAX": 2.0})
    sp = velocity_sp([6.0, 8.0, 5.0])  # too fast in xy and too fast down
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    t, _ = run(m, t, 3.0, sp)
    assert math.hypot(m.velocity[0], m.velocity[1]) == pytest.approx(2.0, abs=1e-3)
    assert m.velocity[2] == pytest.approx(1.5, abs=1e-3)  # MPC_Z_VEL_MAX_DN


def test_landed_ignores_horizontal_setpoints_and_lifts_off_on_climb() -> None:
    m = model()
    m.arm(0.0)
    sp = velocity_sp([3.0, 3.0, 0.0])
    m.receive_setpoint(sp(0.0))
    m.start_offboard(0.0)
    t, _ = run(m, 0.0, 1.0, sp)
    assert np.all(m.position == 0.0) and m.landed == px4.ON_GROUND
    t, _ = run(m, t, 1.0, velocity_sp([0.0, 0.0, -1.0]))
    assert m.landed == px4.IN_AIR and m.position[2] < -0.5


def test_setpoint_loss_gives_hold_with_a_message() -> None:
    m, t = airborne()
    sp = velocity_sp([2.0, 0.0, 0.0])
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    t, _ = run(m, t, 1.0, sp)
    t_last = t
    t, events = run(m, t, 1.5)
    assert m.mode == px4.HOLD
    assert any("offboard" in e.text.lower() for e in events)
    t, _ = run(m, t, 3.0)
    assert np.linalg.norm(m.velocity) < 0.05  # braked and holding
    assert t - t_last > m.params["COM_OF_LOSS_T"]


def test_land_then_auto_disarm_after_com_disarm_land() -> None:
    m, t = airborne()
    m.land(t)
    t_land = None
    for _ in range(1500):
        t += DT
        m.step(t, DT)
        if t_land is None and m.landed == px4.ON_GROUND:
            t_land = t
        if not m.armed:
            break
    assert t_land is not None and not m.armed
    assert t - t_land == pytest.approx(m.params["COM_DISARM_LAND"], abs=2 * DT)


def test_preflight_auto_disarm() -> None:
    m = model(params={"COM_DISARM_PRFLT": 1.0})
    m.arm(0.0)
    _, events = run(m, 0.0, 1.2)
    assert not m.armed and events


def test_wind_pushes_a_hovering_vehicle() -> None:
    m, t = airborne()
    m.wind = np.array([0.0, 2.0, 0.0])  # NED east, m/s^2
    sp = velocity_sp([0.0, 0.0, 0.0])
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    t, _ = run(m, t, 2.0, sp)
    assert m.velocity[1] == pytest.approx(2.0 * m.lag, abs=0.02)  # steady error bias * lag


def test_free_fall_when_disarmed_in_air() -> None:
    m, t = airborne()
    assert m.disarm(t, force=True)[0] == flight.ACCEPTED
    t, _ = run(m, t, 1.0)
    assert m.landed == px4.ON_GROUND and m.position[2] == 0.0


def test_fault_requests_are_validated() -> None:
    assert validate_request({"tracks_drop": True}) == {"tracks_drop": 1.0}
    for bad in ({"link_drop": -1}, {"ack_drop": 2}, {"wind": [1, 2]}, {"refuse_arm": 1},
                {"freeze_mode": "melt"}, {"nope": 1}, {"ack_delay": math.inf}):
        with pytest.raises(ValueError):
            validate_request(bad)
    f = Faults()
    f.apply({"link_drop": 2.0, "freeze_telemetry": True}, now=10.0)
    assert f.link_down(11.9) and not f.link_down(12.1)
    assert f.telemetry_frozen(1e9) and f.to_dict(11.0)["freeze_telemetry"] is None
    f.clear()
    assert not f.link_down(11.0) and not f.telemetry_frozen(11.0)


def parse(*args: str):
    return config_from_args(build_parser().parse_args(list(args)))


def test_options() -> None:
    cfg = parse("--sitl", "--link-drop", "5:2", "--fault-at", '3:{"tracks_drop": 1}',
                "--param", "MIS_TAKEOFF_ALT=4", "--wind", "1,0,0")
    assert ("127.0.0.1", 14540) in cfg.connect_to and ("127.0.0.1", 14550) in cfg.connect_to
    assert [(s.at, s.request) for s in cfg.scheduled] == [
        (3.0, {"tracks_drop": 1}), (5.0, {"link_drop": 2.0})]
    assert cfg.params == {"MIS_TAKEOFF_ALT": 4.0} and cfg.wind == (1.0, 0.0, 0.0)
    assert cfg.position_sigma == 0.21  # what PX4 SIH reports in flight
    assert parse("--position-sigma", "none").position_sigma is None
    assert parse("--position-sigma", "0.5").position_sigma == 0.5
    assert cfg.estimate_drift == 2.0 and parse("--estimate-drift", "none").estimate_drift is None
    for bad in (["--bind", "1.2.3.4"], ["--link-drop", "5"], ["--wind", "1,nan,0"],
                ["--tracks-to", "127.0.0.1:0"], ["--fault-at", '1:{"x": 1}'],
                ["--home", "95,0,0"], ["--ack-drop", "-0.1"], ["--position-sigma", "-1"],
                ["--position-sigma", "far"], ["--estimate-drift", "0"],
                ["--estimate-drift", "soon"]):
        with pytest.raises(ConfigError):
            parse(*bad)


def test_rows_before_the_mission_clock_get_negative_times(tmp_path) -> None:
    log = GroundTruthLog(tmp_path)
    log.trajectory(100.0, np.array([1.0, 2.0, 3.0]), np.zeros(3))
    log.obstacles(100.0, ("a,b",), np.array([[0.0, 0.0, 1.0]]), np.array([0.5]))
    log.start_clock(102.5)
    log.trajectory(103.0, np.array([1.0, 2.0, 3.5]), np.zeros(3))
    log.close(104.0)
    traj = list(csv.reader(open(tmp_path / "trajectory.csv")))
    assert [float(r[0]) for r in traj[1:]] == [-2.5, 0.5]
    obst = list(csv.reader(open(tmp_path / "obstacles.csv")))
    assert obst[1][:2] == ["-2.5000", "a,b"]  # ids with commas are quoted


def test_return_to_launch_flies_home_and_lands() -> None:
    m, t = airborne()
    sp = velocity_sp([2.0, 1.0, 0.0])
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    t, _ = run(m, t, 3.0, sp)
    assert np.hypot(*m.position[:2]) > 3.0
    assert m.return_to_launch(t)[0] == flight.ACCEPTED and m.mode == px4.RTL
    for _ in range(4000):
        t += DT
        m.step(t, DT)
        if m.landed == px4.ON_GROUND:
            break
    assert m.landed == px4.ON_GROUND
    assert np.hypot(*m.position[:2]) < 0.6  # home is the start point


def test_yaw_turns_to_the_setpoint_at_a_bounded_rate() -> None:
    m, t = airborne()
    nan3 = np.full(3, np.nan)
    sp = lambda t: flight.Setpoint(t, 0x09C7, nan3, np.zeros(3), nan3, math.pi / 2, None)  # noqa: E731
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    t, _ = run(m, t, 0.5, sp)
    assert m.yaw == pytest.approx(flight.YAW_RATE_MAX * 0.5, abs=0.02)
    t, _ = run(m, t, 1.0, sp)
    assert m.yaw == pytest.approx(math.pi / 2, abs=1e-6)


def test_position_setpoint_is_reached_without_overshoot() -> None:
    m, t = airborne(params={"MPC_ACC_HOR": 3.0})
    target = np.array([4.0, -3.0, -2.5])
    nan3 = np.full(3, np.nan)
    sp = lambda t: flight.Setpoint(t, 0x0DF8, target, nan3, nan3, None, None)  # noqa: E731
    m.receive_setpoint(sp(t))
    m.start_offboard(t)
    start = m.position.copy()
    progress = []
    for _ in range(1000):
        t += DT
        m.receive_setpoint(sp(t))
        m.step(t, DT)
        progress.append(np.dot(m.position - start, target - start) / np.sum((target - start) ** 2))
    assert np.linalg.norm(m.position - target) < 0.02
    assert max(progress) < 1.02  # braking comes in time


def test_landing_descends_fast_high_and_slowly_near_the_ground() -> None:
    m, t = airborne(alt=20.0)
    m.land(t)
    speeds = {}
    for _ in range(6000):
        t += DT
        m.step(t, DT)
        speeds.setdefault(round(-m.position[2]), m.velocity[2])
        if m.landed == px4.ON_GROUND:
            break
    assert m.landed == px4.ON_GROUND
    assert speeds[15] == pytest.approx(m.params["MPC_Z_VEL_MAX_DN"], abs=0.05)
    assert speeds[2] == pytest.approx(m.params["MPC_LAND_SPEED"], abs=0.05)
    assert speeds[2] < speeds[7] < speeds[15]
