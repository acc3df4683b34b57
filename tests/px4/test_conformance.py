"""Conformance of the mock's `px4` plant with PX4 SITL: the same setpoint script, alike responses.

Both vehicles take off with `action.takeoff()` to 5 m and fly stepfit.CONFORMANCE_SCRIPT
(3 m/s north, 2 m/s west, 2 m/s up, 1 m/s down, each step held 4-6 s) with velocity-only
setpoints through the real MAVSDK. Compared: the parameters PX4 answers, the flown
velocity per axis against script time (RMS difference), and per step the time to 10 %
(dead time plus rise), the fraction reached 5 s after the step and the overshoot; the
takeoff's lift-off and climb times. The mock-only half compares with PX4's flight stored
in tests/data/px4_sitl_conformance.json (`python -m tests.px4.step_response --instance 5
--reference tests/data/px4_sitl_conformance.json`); the `px4` half flies both at once.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest

from tests.px4 import step_response as sr
from vosc_mission.vehicle.mock.process import start_mock

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "px4_sitl_conformance.json"
INSTANCE = 5

# Tolerances, mock vs PX4 SITL, sized by PX4 SITL's own run-to-run spread on a loaded
# 2-core machine (two PX4 flights of this script differ by 0.15 / 0.42 / 0.18 m/s RMS
# north / east / down; the same 2 m/s step flew 0.55-1.06 of its size at 5 s).
VELOCITY_RMS = {"north": 0.30, "east": 0.40, "down": 0.25}  # m/s over the whole script
T10 = 0.15  # s, time to 10 % of a step (dead time plus rise: PX4 0.2-0.3 s horizontal)
RATIO_5S = 0.35  # fraction of the step flown 5 s after it
OVERSHOOT = 0.35  # m/s beyond the commanded velocity (PX4 alone: 0-0.36 m/s on 2 m/s steps)
LIFTOFF = 1.0  # s, takeoff command to 0.1 m
# s, takeoff command to 90 % of the hover altitude: PX4's own t90 to 5 m ranged 8.8-12.75 s
# over the runs here (its climb 1.15-1.5 m/s; the mock's plant flies 8.5 s): 2.0 s and then
# 3.0 s each failed one clean-clone CI run on PX4's spread alone (10.92 and 12.75 s)
TAKEOFF_T90 = 4.5


def _figure(step: dict, key: str) -> float:
    """A step figure; "overshoot" in m/s beyond the commanded velocity."""
    if key == "overshoot":
        return step["overshoot_pct"] / 100.0 * abs(step["v_to"] - step["v_before"])
    return step[key]


def compare(mock: dict, px4: dict) -> list[str]:
    """Where `mock` departs from `px4` (summaries of step_response.summary) beyond the
    tolerances; empty when they conform."""
    bad = []
    n = min(len(mock["t"]), len(px4["t"]))
    vm, vp = np.asarray(mock["v"])[:n], np.asarray(px4["v"])[:n]
    for a, axis in enumerate(("north", "east", "down")):
        rms = float(np.sqrt(np.mean((vm[:, a] - vp[:, a]) ** 2)))
        if rms > VELOCITY_RMS[axis]:
            bad.append(f"{axis}: velocity RMS difference {rms:.2f} > {VELOCITY_RMS[axis]} m/s")
    if len(mock["steps"]) != len(px4["steps"]):
        bad.append(f"steps found: mock {len(mock['steps'])}, PX4 {len(px4['steps'])}")
    for sm, sp in zip(mock["steps"], px4["steps"], strict=False):
        name = f"{sp['axis']} {sp['v_from']:+g}->{sp['v_to']:+g}"
        for key, tol in (("t10", T10), ("ratio_5s", RATIO_5S), ("overshoot", OVERSHOOT)):
            a, b = _figure(sm, key), _figure(sp, key)
            if np.isfinite(a) and np.isfinite(b) and not abs(a - b) <= tol:
                bad.append(f"{name}: {key} mock {a:.2f} vs PX4 {b:.2f} (tolerance {tol})")
    for key, tol in (("liftoff_s", LIFTOFF), ("t90_s", TAKEOFF_T90)):
        a, b = mock["takeoff"][key], px4["takeoff"][key]
        if not abs(a - b) <= tol:
            bad.append(f"takeoff {key}: mock {a:.2f} vs PX4 {b:.2f} s (tolerance {tol})")
    for name, value in px4["params"].items():
        if mock["params"].get(name) != pytest.approx(value, abs=1e-4):
            bad.append(f"param {name}: mock {mock['params'].get(name)} vs PX4 {value}")
    return bad


def fly_mock() -> dict:
    """The conformance flight on the mock (px4 plant, the default); its summary. The plant
    is compared with PX4's truth: the mock reports its true state here (no estimate drift,
    which tests/px4/estimate_error.py measures on its own)."""
    with start_mock(health_delay=0.5, estimate_drift="none") as mock:
        flight = sr.fly_conformance(mock.mavsdk_url)
    tel = np.array(flight.telem, float)  # the true state, as reported
    return sr.summary(flight, tel)


@pytest.mark.e2e
def test_mock_flies_the_script_like_the_recorded_px4() -> None:
    px4 = json.loads(REFERENCE.read_text())
    mock = fly_mock()
    assert compare(mock, px4) == []


@pytest.mark.px4
@pytest.mark.e2e
def test_mock_and_px4_sitl_fly_the_script_alike(px4_sitl) -> None:
    sitl, truth = px4_sitl(INSTANCE)
    tmp = Path(sitl.workdir)
    out: dict = {}

    def run_mock() -> None:
        try:
            out["mock"] = fly_mock()
        except Exception as exc:  # re-raised below, in the test's thread
            out["mock_error"] = exc

    th = threading.Thread(target=run_mock)
    th.start()
    flight = sr.fly_conformance(sitl.mavsdk_url)
    th.join(120.0)
    if "mock_error" in out:
        raise out["mock_error"]
    px4 = sr.summary(flight, sr.truth_ned(truth.rows()))
    (tmp / "conformance.json").write_text(json.dumps({"mock": out["mock"], "px4": px4}))
    assert compare(out["mock"], px4) == [], f"summaries in {tmp / 'conformance.json'}"
