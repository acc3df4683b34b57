"""The optional rotorpy quadrotor plant (`--plant quad`, `quad` extra): slow, not default.

Run with `pytest -m slow tests/e2e/test_mock_quad.py` after `pip install 'vosc-mission[quad]'`.
rotorpy is imported inside the tests so the default suite collects without it; without
it they are skipped.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vosc_mission.vehicle.mock import flight, px4

pytestmark = pytest.mark.slow
DT = 0.01


def test_quad_plant_flies_takeoff_velocity_and_land() -> None:
    pytest.importorskip("rotorpy", reason="the quad plant needs the quad extra")
    from vosc_mission.vehicle.mock.quad import RotorpyPlant

    m = flight.FlightModel(position=np.zeros(3), params=px4.Params({"MIS_TAKEOFF_ALT": 2.0}),
                           plant=RotorpyPlant(lag=0.1))
    m.arm(0.0)
    m.takeoff(0.0, math.nan, 0.0)
    t = 0.0
    while m.mode == px4.TAKEOFF and t < 10.0:
        t += DT
        m.step(t, DT)
    assert m.mode == px4.HOLD and -m.position[2] == pytest.approx(2.0, abs=0.2)
    nan3 = np.full(3, np.nan)
    cmd = np.array([2.0, 0.0, 0.0])
    accels = []
    for _ in range(300):
        t += DT
        m.receive_setpoint(flight.Setpoint(t, 0x09C7, nan3, cmd, nan3, 0.0, None))
        if m.mode != px4.OFFBOARD:
            assert m.start_offboard(t)[0] == flight.ACCEPTED
        m.step(t, DT)
        accels.append(np.linalg.norm(m.acceleration))
    assert m.velocity[0] == pytest.approx(2.0, abs=0.1)
    assert abs(m.position[2] + 2.0) < 0.3
    assert max(accels) < m.params["MPC_ACC_HOR"] * 1.5  # the limit, plus rotor dynamics
    m.land(t)
    for _ in range(1500):
        t += DT
        m.step(t, DT)
        if not m.armed:
            break
    assert m.landed == px4.ON_GROUND and not m.armed


def test_mock_process_runs_the_quad_plant() -> None:
    pytest.importorskip("rotorpy", reason="the quad plant needs the quad extra")
    from tests.fakes import Gcs, mock

    with mock(plant="quad", param={"MIS_TAKEOFF_ALT": 1.0}) as m:
        g = Gcs(m.mavlink_port)
        g.hello()
        g.wait("HEARTBEAT")
        assert g.command(400, 1).result == 0
        assert g.command(22).result == 0
        st = m.wait_for(lambda s: s["mode"] == "HOLD" and s["in_air"], timeout=10.0)
        assert -st["position_ned"][2] == pytest.approx(1.0, abs=0.25)
        assert st["counters"]["late_steps"] == 0
        g.close()
