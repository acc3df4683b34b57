"""The mock PX4 vehicle driven by the real MAVSDK (and a pymavlink ground station).

Every test starts its own mock on free ports (port 0) and checks the child is gone after.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import (
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink

from tests.fakes import Gcs, connect, mock, poll, process_gone, until
from vosc_mission.tracks import TrackError, decode_message
from vosc_mission.vehicle.mock import px4

pytestmark = pytest.mark.e2e



def test_mavsdk_full_flight_and_ground_truth(tmp_path: Path) -> None:
    """connect, health, arm, takeoff, offboard refused/started, velocity, stop->hold, land,
    auto-disarm; the logs have the simulator's headers and negative t before offboard."""
    log = tmp_path / "log"

    async def fly(port: int) -> dict:
        sdk, system, t_connect = await connect(port)
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        health = await poll(tel.health, lambda h: h.is_armable, 5.0)
        assert health.is_global_position_ok and health.is_home_position_ok
        await act.set_takeoff_altitude(2.0)
        assert await act.get_takeoff_altitude() == pytest.approx(2.0)
        await act.arm()
        await poll(tel.armed, bool, 2.0)
        await act.takeoff()
        await poll(tel.flight_mode, lambda m: m == FlightMode.TAKEOFF, 2.0)
        await poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 10.0)
        pv = await tel.position_velocity_ned()
        assert pv.position.down_m == pytest.approx(-2.0, abs=0.2)
        assert await tel.in_air()
        with pytest.raises(OffboardError) as err:
            await off.start()
        assert err.value.result == OffboardResult.NO_SETPOINT_SET
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        t_cmd = time.monotonic()
        await off.start()
        await poll(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 1.0)
        lag_mode = time.monotonic() - t_cmd
        p0 = (await tel.position_velocity_ned()).position
        await off.set_velocity_ned(VelocityNedYaw(1.5, -1.0, 0.0, 0.0))  # north, west
        await asyncio.sleep(2.0)
        pv = await tel.position_velocity_ned()
        dn, de = pv.position.north_m - p0.north_m, pv.position.east_m - p0.east_m
        assert dn > 1.5 and de < -1.0 and abs(pv.position.down_m + 2.0) < 0.3
        assert pv.velocity.north_m_s == pytest.approx(1.5, abs=0.2)
        await off.stop()
        await poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 1.0)
        await act.land()
        await poll(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 10.0)
        t_landed = time.monotonic()
        await poll(tel.armed, lambda a: not a, 5.0)
        disarm_after = time.monotonic() - t_landed
        sdk.destroy()
        return {"connect": t_connect, "offboard_mode_lag": lag_mode, "disarm_after": disarm_after}

    with mock(log=log) as m:
        figures = asyncio.run(fly(m.mavlink_port))
        status = m.status()
        assert m.terminate() == 0  # SIGTERM: logs flushed, exit 0
    print("measured:", json.dumps(figures))
    assert figures["connect"] < 2.0
    assert 1.0 < figures["disarm_after"] < 4.0  # COM_DISARM_LAND = 2 s
    assert status["mission_time"] > 0 and not status["armed"]
    rows = {name: list(csv.reader(open(log / f"{name}.csv"))) for name in
            ("trajectory", "obstacles", "setpoints", "events")}
    assert rows["trajectory"][0] == ["t", "x", "y", "z", "vx", "vy", "vz"]
    assert rows["obstacles"][0] == ["t", "id", "x", "y", "z", "radius"]
    assert rows["setpoints"][0][:4] == ["recv_time", "t", "frame", "type_mask"]
    traj = np.array(rows["trajectory"][1:], float)
    assert traj[0, 0] < 0 < traj[-1, 0]  # mission time: negative before offboard
    assert np.all(np.diff(traj[:, 0]) > 0)
    assert traj[:, 3].max() == pytest.approx(2.0, abs=0.2)  # ENU z up
    assert rows["setpoints"][0][-1] == "kernel_time"
    sp = np.array(rows["setpoints"][1:], float)
    assert len(sp) > 20 and set(sp[:, 3].astype(int)) == {0x09C7}
    # Kernel receive stamps: in order, and before the mock handled the datagram.
    assert np.all(np.diff(sp[:, -1]) >= 0)
    assert np.all((sp[:, 0] - sp[:, -1] >= 0) & (sp[:, 0] - sp[:, -1] < 1.0))
    # The vehicle flew north (ENU +y) and west (ENU -x) while in offboard.
    off = traj[(traj[:, 0] > 1.2) & (traj[:, 0] < 2.0)]
    assert np.all(off[:, 5] > 0.5) and np.all(off[:, 4] < -0.3)


def test_arm_refused_until_healthy_and_when_configured() -> None:
    async def attempt(port: int, handle) -> list:
        sdk, system, _ = await connect(port)
        act, results = ActionAsync(system), []
        for _ in range(2):
            try:
                await act.arm()
                results.append(ActionResult.SUCCESS)
            except ActionError as exc:
                results.append(exc.result)
        sdk.destroy()
        return results

    with mock(health_delay=600.0) as m:  # never healthy: PX4's preflight checks fail
        res = asyncio.run(attempt(m.mavlink_port, m))
        assert not m.status()["armed"]
    assert res == [ActionResult.COMMAND_DENIED] * 2
    with mock(refuse_arm=True) as m:
        res = asyncio.run(attempt(m.mavlink_port, m))
        assert not m.status()["armed"]
    assert res == [ActionResult.COMMAND_DENIED] * 2


def test_offboard_refused_when_configured_then_allowed() -> None:
    async def run(port: int, handle) -> None:
        sdk, system, _ = await connect(port)
        act, off, tel = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await act.arm()
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        with pytest.raises(OffboardError) as err:
            await off.start()
        assert err.value.result == OffboardResult.COMMAND_DENIED
        handle.fault(refuse_offboard=False)
        await off.start()
        await poll(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 1.0)
        # A position setpoint: lift off (the climb part) and go there.
        await off.set_position_ned(PositionNedYaw(1.0, -1.0, -1.5, 0.0))

        def near(pv) -> bool:
            p = pv.position
            return math.dist((p.north_m, p.east_m, p.down_m), (1.0, -1.0, -1.5)) < 0.25

        await poll(tel.position_velocity_ned, near, 8.0)
        sdk.destroy()

    with mock(refuse_offboard=True) as m:
        asyncio.run(run(m.mavlink_port, m))


def test_acks_dropped_or_late_give_mavsdk_timeouts() -> None:
    async def run(port: int, handle) -> dict:
        sdk, system, _ = await connect(port)
        act = ActionAsync(system)
        out = {}
        handle.fault(ack_drop=1.0)
        t0 = time.monotonic()
        with pytest.raises(ActionError) as err:
            await act.arm()
        out["drop"] = (err.value.result, time.monotonic() - t0)
        handle.fault(ack_drop=0.0, ack_delay=2.5)  # beyond 3 x 0.5 s retries
        with pytest.raises(ActionError) as err:
            await act.disarm()
        out["delay"] = err.value.result
        handle.fault(ack_delay=0.1)  # within the first timeout: fine
        await act.arm()
        sdk.destroy()
        return out

    with mock() as m:
        out = asyncio.run(run(m.mavlink_port, m))
        assert m.status()["counters"]["acks_dropped"] >= 3  # MAVSDK retried
    assert out["drop"][0] == ActionResult.TIMEOUT
    assert out["delay"] == ActionResult.TIMEOUT
    print(f"measured: MAVSDK gives up after {out['drop'][1]:.2f} s without acks")


def test_link_drop_is_a_connection_loss_and_recovers() -> None:
    async def run(port: int, handle) -> tuple[float, float]:
        sdk, system, _ = await connect(port)
        states = system.is_connected_state()
        handle.fault(link_drop=4.0)
        t0 = time.monotonic()
        await until(states, lambda c: not c, 6.0)
        lost = time.monotonic() - t0
        await until(states, bool, 4.0)
        back = time.monotonic() - t0
        sdk.destroy()
        return lost, back

    with mock() as m:
        lost, back = asyncio.run(run(m.mavlink_port, m))
    assert 2.0 < lost < 4.0 < back  # MAVSDK's link timeout is 3 s
    print(f"measured: connection lost after {lost:.2f} s, back after {back:.2f} s")


def test_second_ground_station_beside_mavsdk() -> None:
    async def run(port: int, gcs: Gcs) -> None:
        sdk, system, _ = await connect(port)
        gcs.hello()
        beats = [m for _, m in gcs.collect(1.2) if m.get_type() == "HEARTBEAT"]
        assert beats and all(b.autopilot == mavlink.MAV_AUTOPILOT_PX4 for b in beats)
        assert beats[0].get_srcComponent() == 1
        await ActionAsync(system).arm()
        _, hb = gcs.wait("HEARTBEAT", 1.0, lambda b: b.base_mode & 128)
        assert hb.custom_mode == px4.HOLD and await system.is_connected()
        sdk.destroy()

    with mock() as m:
        gcs = Gcs(m.mavlink_port)
        asyncio.run(run(m.mavlink_port, gcs))
        gcs.close()


def test_setpoint_rules_loss_to_hold_and_message_intervals() -> None:
    """Offboard needs a setpoint in the last second; losing the stream > COM_OF_LOSS_T
    gives Hold with a STATUSTEXT; horizontal setpoints are ignored on the ground;
    SET_MESSAGE_INTERVAL, params and freeze/wind faults act as documented."""
    with mock(param={"MIS_TAKEOFF_ALT": 1.0, "MPC_TKO_SPEED": 3.0}) as m:
        g = Gcs(m.mavlink_port)
        g.hello()
        g.wait("HEARTBEAT")
        # Parameters: list (int encoded bytewise), set.
        g.send(g.mav.param_request_list_encode(1, 1))
        params = {p.param_id: p for _, p in g.collect(0.5) if p.get_type() == "PARAM_VALUE"}
        assert set(params) >= {"MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP",
                               "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR", "COM_OF_LOSS_T", "COM_RCL_EXCEPT"}
        rcl = params["COM_RCL_EXCEPT"]
        assert rcl.param_type == px4.PARAM_INT32
        assert px4.decode_param(rcl.param_value, px4.PARAM_INT32) == 4.0
        # Message interval: LOCAL_POSITION_NED at 10 Hz, then off.
        lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        assert g.command(511, lpn, 100_000).result == 0
        n = sum(1 for _, x in g.collect(1.0) if x.get_type() == "LOCAL_POSITION_NED")
        assert 7 <= n <= 13
        assert g.command(511, lpn, -1).result == 0
        assert not [x for _, x in g.collect(0.4) if x.get_type() == "LOCAL_POSITION_NED"]
        assert g.command(511, lpn, 0).result == 0  # back to the default
        # Commands for another system or component are ignored silently (PX4 does so).
        for target in ((42, 1), (1, 42)):
            g.send(g.mav.command_long_encode(*target, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        assert not [x for _, x in g.collect(0.3) if x.get_type() == "COMMAND_ACK"]
        assert not m.status()["armed"]
        assert g.command(31000, 0).result == mavlink.MAV_RESULT_UNSUPPORTED
        # A stale setpoint (> 1 s old) does not allow offboard; a fresh one does.
        assert g.command(400, 1).result == 0
        g.setpoint_velocity(3.0, 0.0, 0.0)  # horizontal only, on the ground
        g.collect(1.2)  # wait reading: 1.2 s of the stream in a full socket drops the ack
        assert g.command(176, 1, px4.MAIN_OFFBOARD, 0).result == mavlink.MAV_RESULT_DENIED
        g.setpoint_velocity(3.0, 0.0, 0.0)
        t_cmd = time.monotonic()
        g.send(g.mav.command_long_encode(1, 1, 176, 0, 1, px4.MAIN_OFFBOARD, 0, 0, 0, 0, 0))
        t_hb, _ = g.wait("HEARTBEAT", 1.0, lambda b: b.custom_mode == px4.OFFBOARD)
        t_ack, ack = g.wait("COMMAND_ACK", 1.0, lambda a: a.command == 176)
        assert ack.result == 0 and t_hb <= t_ack  # the new state is out before the ack
        print(f"measured: DO_SET_MODE -> OFFBOARD heartbeat {1e3 * (t_hb - t_cmd):.2f} ms")
        for _ in range(5):
            g.setpoint_velocity(3.0, 0.0, 0.0)
            time.sleep(0.05)
        st = m.status()
        assert st["mode"] == "OFFBOARD" and st["landed_state"] == "ON_GROUND"
        assert st["position_ned"][:2] == [0.0, 0.0]  # ignored while landed
        # Climb, then stop streaming: Hold after COM_OF_LOSS_T with a STATUSTEXT.
        for _ in range(15):
            g.setpoint_velocity(0.0, 0.0, -2.0)
            time.sleep(0.05)
        t_last = time.monotonic()
        t_hold, _ = g.wait("HEARTBEAT", 3.0, lambda b: b.custom_mode == px4.HOLD)
        assert 0.9 < t_hold - t_last < 1.5
        st = m.status()
        assert st["in_air"] and st["mode"] == "HOLD"
        # Freeze telemetry: no position messages, heartbeats continue.
        m.fault(freeze_telemetry=0.8)
        g.collect(0.05)  # what was sent before the freeze and still waits in our socket
        got = [x.get_type() for _, x in g.collect(0.55)]
        assert "HEARTBEAT" in got or "SYS_STATUS" in got
        assert "LOCAL_POSITION_NED" not in got and "GLOBAL_POSITION_INT" not in got
        time.sleep(0.3)
        assert any(x.get_type() == "LOCAL_POSITION_NED" for _, x in g.collect(0.3))
        # Wind: a constant push east drifts a hovering vehicle east.
        e0 = m.status()["position_ned"][1]
        m.fault(wind=[3.0, 0.0, 0.0])
        time.sleep(1.0)
        assert m.status()["position_ned"][1] > e0 + 0.05
        g.close()


def test_tracks_world_clock_and_faults(tmp_path: Path) -> None:
    """With --mission and --tracks-to: tracks decode, obstacles are still before offboard
    and move per the mission after; corrupt tracks fail to decode; ground truth matches."""
    mission = tmp_path / "m.yaml"
    mission.write_text(
        "name: mock-e2e\nframe: local_enu\n"
        "vehicle: {max_speed: 3.0, max_accel: 3.0, body_radius: 0.3, sensing_range: 30.0}\n"
        "route: [[2, 1, 2.0], [20, 1, 2.0]]\n"
        "obstacles:\n"
        "  - {id: mover, position: [10, 5, 2.0], velocity: [0, -1.0, 0], radius: 0.5}\n"
        "  - {id: far, position: [200, 0, 2.0], velocity: [0, 0, 0], radius: 0.5}\n"
    )
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)

    def tracks(seconds: float) -> list:
        out, bad, deadline = [], 0, time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data = rx.recvfrom(65_535)[0]
                out.append(decode_message(data))
            except TrackError:
                bad += 1
            except socket.timeout:
                break
        return out, bad

    log = tmp_path / "log"
    with mock(mission=mission, tracks_to=f"127.0.0.1:{rx.getsockname()[1]}", log=log,
              track_rate=20.0, track_noise=0.0) as m:
        st = m.status()
        assert st["position_enu"] == [2.0, 1.0, 0.0] and st["mission_time"] is None
        before, bad = tracks(0.5)
        assert not bad and 5 <= len(before) <= 14
        assert all([t.id for t in msg] == ["mover"] for msg in before)  # "far" out of range
        assert {tuple(msg[0].position) for msg in before} == {(10.0, 5.0, 2.0)}
        g = Gcs(m.mavlink_port)
        g.hello()
        g.wait("HEARTBEAT")
        g.setpoint_velocity(0.0, 0.0, 0.0)
        assert g.command(176, 1, px4.MAIN_OFFBOARD, 0).result == 0
        t_start = time.monotonic()
        for _ in range(10):
            g.setpoint_velocity(0.0, 0.0, 0.0)
            time.sleep(0.05)
        after, _ = tracks(0.3)
        t_now = time.monotonic() - t_start
        y = after[-1][0].position[1]
        assert y == pytest.approx(5.0 - t_now, abs=0.25)  # moving at -1 m/s north
        assert after[-1][0].covariance is not None
        m.fault(tracks_corrupt=1.0)
        _, bad = tracks(0.3)
        assert bad >= 3
        m.fault(tracks_corrupt=0.0, tracks_drop=1.0)
        silent, bad = tracks(0.3)
        assert not silent and not bad
        g.close()
    obst = list(csv.reader(open(log / "obstacles.csv")))[1:]
    mover = np.array([[float(r[0]), float(r[3])] for r in obst if r[1] == "mover"])
    still, moving = mover[mover[:, 0] <= 0], mover[mover[:, 0] > 0.1]
    assert len(still) and np.all(still[:, 1] == 5.0)
    assert np.allclose(moving[:, 1], 5.0 - moving[:, 0], atol=1e-3)


def test_no_orphan_when_the_parent_is_killed(tmp_path: Path) -> None:
    code = (
        "import sys, time\n"
        "from vosc_mission.vehicle.mock.process import launch_mock\n"
        "m = launch_mock(health_delay=0)\n"
        "print(m.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert not process_gone(child)
    parent.send_signal(signal.SIGKILL)
    parent.wait(5)
    deadline = time.monotonic() + 4.0
    while not process_gone(child) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert process_gone(child), "mock outlived its killed parent"


def test_bad_options_exit_2_with_one_line(tmp_path: Path) -> None:
    for args in (["--rate", "0"], ["--bind", "nonsense"], ["--tracks-drop", "2"],
                 ["--mission", str(tmp_path / "missing.yaml")], ["--fault-at", "3:{bad"],
                 ["--param", "NOPE=1"]):
        res = subprocess.run([sys.executable, "-m", "vosc_mission.vehicle.mock", *args],
                             capture_output=True, text=True, timeout=30)
        assert res.returncode == 2, args
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
        assert res.stdout == ""
    # The same parser behind `vosc mock-vehicle`.
    cli = [sys.executable, "-m", "vosc_mission.cli", "mock-vehicle"]
    res = subprocess.run([*cli, "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "--refuse-offboard" in res.stdout
    res = subprocess.run([*cli, "--wind", "1,2"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "--wind" in res.stderr


def test_sitl_style_mock_sends_to_a_listening_mavsdk() -> None:
    """--connect-to: the mock speaks first, to MAVSDK listening like on PX4 SITL's 14540."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()

    async def run() -> float:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        with mock(connect_to=[f"127.0.0.1:{port}"]) as m:
            t0 = time.monotonic()
            system = await sdk.first_autopilot(timeout_s=3.0)
            assert system is not None
            found = time.monotonic() - t0
            await ActionAsync(system).arm()  # replies reach the mock's socket
            assert m.status()["armed"]
        sdk.destroy()
        return found

    found = asyncio.run(run())
    print(f"measured: listening MAVSDK found the mock {found:.3f} s after its ready line")


def test_in_process_vehicle_in_a_thread(tmp_path: Path) -> None:
    import threading

    from vosc_mission.vehicle.mock.config import MockConfig
    from vosc_mission.vehicle.mock.server import MockVehicle

    vehicle = MockVehicle(MockConfig(health_delay=0.0, log_dir=tmp_path))
    port, _ = vehicle.open()
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        g = Gcs(port)
        g.hello()
        _, hb = g.wait("HEARTBEAT", 2.0)
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.get_srcSystem() == 1
        assert g.command(400, 1).result == 0
        g.close()
    finally:
        vehicle.request_stop()
        thread.join(5.0)
        vehicle.close()
    assert not thread.is_alive()
    assert "cmd=400 result=0" in (tmp_path / "events.csv").read_text()


def test_setpoints_carry_the_kernel_receive_time(tmp_path: Path) -> None:
    """setpoints.csv kernel_time is when the datagram arrived, not when the mock got to it:
    setpoints sent 20 ms apart and read 0.2 s later keep their 20 ms spacing (Linux)."""
    from vosc_mission.vehicle.mock import server
    from vosc_mission.vehicle.mock.config import MockConfig

    vehicle = server.MockVehicle(MockConfig(health_delay=0.0, log_dir=tmp_path))
    port, _ = vehicle.open()
    g = Gcs(port)
    sent = []
    try:
        for i in range(5):
            sent.append(time.time())
            g.send(g.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09C7, 0, 0, 0, 0.1 * i, 0, 0,
                0, 0, 0, 0, 0))
            time.sleep(0.02)
        time.sleep(0.2)  # the mock is "busy": the datagrams wait in the socket
        vehicle._drain_mavlink(time.monotonic())
    finally:
        g.close()
        vehicle.close()
    with (tmp_path / "setpoints.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["vx"]) for r in rows] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    kernel = np.array([float(r["kernel_time"]) for r in rows])
    handled = np.array([float(r["recv_time"]) for r in rows])
    assert np.all(np.diff(kernel) > 0)
    assert np.all(handled >= kernel)
    if server.SO_TIMESTAMPNS is not None:  # Linux: the kernel's stamp, within 50 ms of the send
        assert np.all(np.abs(kernel - np.array(sent)) < 0.05), kernel - np.array(sent)
        assert np.all(handled - kernel > 0.15)
        assert np.diff(kernel) == pytest.approx(np.diff(sent), abs=0.01)
    else:  # elsewhere: the time the mock read the datagram
        assert np.all(kernel - np.array(sent) > 0.15)


def test_hostile_datagrams_do_not_stop_the_vehicle() -> None:
    """Random bytes and broken MAVLink on the MAVLink port, junk on the control port."""
    rng = np.random.default_rng(7)
    with mock() as m:
        g = Gcs(m.mavlink_port)
        g.hello()
        g.wait("HEARTBEAT")
        good = g.mav.heartbeat_encode(6, 8, 0, 0, 4).pack(g.mav)
        for k in range(1500):
            if k % 3 == 0:
                data = bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
            elif k % 3 == 1:  # valid start, corrupted body / crc
                data = bytearray(good)
                data[int(rng.integers(1, len(data)))] ^= 0xFF
                data = bytes(data)
            else:
                data = b"\xfd" + bytes(rng.integers(0, 256, 40, dtype=np.uint8))
            g.sock.sendto(data, g.addr)
        ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctl.settimeout(1.0)
        for junk in (b"\xff\xfe", b"[1, 2]", b'{"cmd": "fault", "wind": "strong"}',
                     b'{"cmd": "fault", "link_drop": NaN}', b'{"cmd": 7}', b"{" * 5000,
                     b'{"cmd": "param", "name": "MPC_ACC_HOR", "value": "x"}'):
            ctl.sendto(junk, ("127.0.0.1", m.control_port))
            reply = json.loads(ctl.recvfrom(65_535)[0])
            assert reply["ok"] is False and reply["error"]
        ctl.close()
        st = m.status()
        assert st["counters"]["bad_datagrams"] > 0 and st["mode"] == "HOLD"
        assert g.command(400, 1).result == 0  # still answers commands
        assert m.status()["armed"]
        g.close()


def test_scheduled_faults_follow_the_mission_clock() -> None:
    """--freeze-telemetry AT:FOR and --fault-at start when mission time (OFFBOARD) reaches AT."""
    with mock(freeze_telemetry="0.4:0.6", fault_at='0.2:{"refuse_arm": true}') as m:
        g = Gcs(m.mavlink_port)
        g.hello()
        g.wait("HEARTBEAT")
        time.sleep(0.6)
        assert not m.status()["faults"]["refuse_arm"]  # clock not started: nothing yet
        g.setpoint_velocity(0.0, 0.0, 0.0)
        assert g.command(176, 1, px4.MAIN_OFFBOARD, 0).result == 0
        t0 = time.monotonic()
        got = [(t - t0, x.get_type()) for t, x in g.collect(1.5)]
        pos = np.array([t for t, kind in got if kind == "LOCAL_POSITION_NED"])
        gaps = np.diff(pos)
        k = int(np.argmax(gaps))
        assert gaps[k] == pytest.approx(0.6, abs=0.1) and pos[k] == pytest.approx(0.4, abs=0.1)
        assert m.status()["faults"]["refuse_arm"]
        assert g.command(400, 1).result == mavlink.MAV_RESULT_DENIED
        g.close()


@pytest.mark.parametrize(("sigma", "expected"), [("0.3", 0.09), ("none", None)])
def test_odometry_covariance_reaches_the_service_link(sigma: str, expected) -> None:
    """The mock reports its position variance in ODOMETRY as PX4 does; the service's
    MAVSDK link reads it (None for MAVLink's 'unknown')."""
    from vosc_mission.vehicle.mavsdk_link import MavsdkLink

    async def read(url: str):
        link = MavsdkLink()
        await link.connect(url, 10.0)
        try:
            for _ in range(40):
                cov = link.state().position_covariance_ned
                if cov is not None:
                    return cov
                await asyncio.sleep(0.05)
            return None
        finally:
            await link.close()

    with mock(position_sigma=sigma) as m:
        cov = asyncio.run(read(m.mavsdk_url))
    if expected is None:
        assert cov is None
    else:
        assert np.allclose(cov, np.eye(3) * expected, atol=1e-6)


def test_the_reported_position_wanders_from_the_truth_as_an_estimate(tmp_path) -> None:
    """--estimate-drift: MAVSDK sees a position that wanders by about --position-sigma
    around the vehicle standing still on the ground, the truth log does not move."""
    sigma = 0.3

    async def sample(port: int) -> np.ndarray:
        sdk, system, _ = await connect(port)
        tel = TelemetryAsync(system)
        await tel.set_rate_position_velocity_ned(20.0)
        rows = []
        while len(rows) < 60:
            p = (await tel.position_velocity_ned()).position
            if math.isfinite(p.north_m):  # NaN until the first message
                rows.append((p.north_m, p.east_m, p.down_m))
            await asyncio.sleep(0.05)
        sdk.destroy()
        return np.array(rows)

    with mock(estimate_drift="0.3", position_sigma=str(sigma), log=str(tmp_path)) as m:
        pos = asyncio.run(sample(m.mavlink_port))
    truth = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.ptp(truth[:, 1:4], axis=0).max() == 0.0  # standing still
    spread = pos.std(axis=0)
    assert np.all(spread > 0.02) and np.all(np.abs(pos) < 5.0 * sigma), (spread, pos)
