"""`vosc check` against the mock vehicle through the real MAVSDK (each test its own ports)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from vosc_mission.preflight import PARAMS, REQUIRED_HEALTH
from vosc_mission.vehicle.mock.process import start_mock

pytestmark = pytest.mark.e2e

VOSC = [sys.executable, "-m", "vosc_mission.cli"]


@contextmanager
def mock_vehicle(*args: str) -> Iterator[int]:
    """The mock as a subprocess on a free loopback port (the project's own launcher, no
    orphan left behind); yields its MAVLink port."""
    with start_mock(extra_args=["--bind", "127.0.0.1:0", *args]) as mock:
        yield int(mock.mavlink_port)


def vosc_check(*args: str, timeout: float = 60) -> tuple[int, dict | None, str]:
    proc = subprocess.run([*VOSC, "check", *args], capture_output=True, text=True, timeout=timeout)
    doc = json.loads(proc.stdout) if "--json" in args and proc.stdout.strip() else None
    return proc.returncode, doc, proc.stdout + proc.stderr


def mission_file(tmp_path: Path, max_speed: float, max_accel: float) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(
        textwrap.dedent(
            f"""\
            name: check-e2e
            frame: local_enu
            vehicle: {{max_speed: {max_speed}, max_accel: {max_accel}, body_radius: 0.3,
                       sensing_range: 8.0}}
            route:
              - [0, 0, 2]
              - [10, 0, 2]
            """
        )
    )
    return path


def test_check_reports_what_the_mock_vehicle_says(tmp_path: Path) -> None:
    with mock_vehicle() as port:
        code, doc, text = vosc_check("--connect", f"udpout://127.0.0.1:{port}", "--json")
    assert code == 0, text
    assert doc is not None and doc["ready"] is True
    vehicle = doc["vehicle"]
    assert vehicle["firmware"] and vehicle["firmware"][0].isdigit()
    assert vehicle["armed"] is False
    assert vehicle["flight_mode"] not in (None, "UNKNOWN")
    assert all(vehicle["health"][flag] is True for flag in REQUIRED_HEALTH)
    # The mock's values are PX4's defaults (vehicle/mock/px4.py PARAM_SPECS).
    from vosc_mission.vehicle.mock.px4 import PARAM_SPECS

    defaults = {s.name: s.default for s in PARAM_SPECS}
    for name in PARAMS:
        assert vehicle["params"][name] == pytest.approx(defaults[name]), name
    assert vehicle["errors"] == {}


def test_check_with_mission_exceeding_the_limits_says_what_it_gets(tmp_path: Path) -> None:
    mission = mission_file(tmp_path, max_speed=4.0, max_accel=5.0)
    with mock_vehicle("--param", "COM_RCL_EXCEPT=0") as port:
        code, doc, text = vosc_check(
            "--connect", f"udpout://127.0.0.1:{port}", "--mission", str(mission), "--json"
        )
    assert code == 3, text
    assert doc is not None and doc["ready"] is False
    failing = {f["item"] for f in doc["findings"] if f["level"] == "fail"}
    # 4 m/s > MPC_Z_VEL_MAX_UP 3 and MPC_Z_VEL_MAX_DN 1.5, 5 > MPC_ACC_HOR 3: flown within
    # them and said so; no RC and COM_RCL_EXCEPT without the offboard bit: refused.
    assert failing == {"COM_RCL_EXCEPT"}
    info = {f["item"]: f["message"] for f in doc["findings"] if f["level"] == "info"}
    assert "up to 5 m/s^2" in info["MPC_ACC_HOR"]  # PX4's own modes only, not offboard
    assert "3 m/s climb" in info["MPC_Z_VEL_MAX_UP"] and "1.5 m/s descent" in info["MPC_Z_VEL_MAX_DN"]


def test_check_with_mission_within_raised_limits_is_ready(tmp_path: Path) -> None:
    mission = mission_file(tmp_path, max_speed=4.0, max_accel=5.0)
    params = ["MPC_Z_VEL_MAX_UP=4", "MPC_Z_VEL_MAX_DN=4", "MPC_ACC_HOR=6"]
    args = [a for p in params for a in ("--param", p)]
    with mock_vehicle(*args) as port:
        code, _, text = vosc_check(
            "--connect", f"udpout://127.0.0.1:{port}", "--mission", str(mission)
        )
    assert code == 0, text
    assert "\nREADY" in text and "NOT READY" not in text


def test_check_times_out_with_exit_4_when_nobody_answers() -> None:
    with mock_vehicle() as port:
        pass  # the port is free again: nobody answers there
    code, _, text = vosc_check("--connect", f"udpout://127.0.0.1:{port}", "--timeout", "1")
    assert code == 4, text
    assert "no autopilot heartbeat" in text


@pytest.mark.parametrize(
    "args",
    [
        ["--connect", "http://example"],
        ["--connect", "serial:///dev/ttyAMA0"],
        ["--timeout", "0"],
        ["--timeout", "nan"],
        ["--mission", "/nonexistent/mission.yaml"],
    ],
)
def test_check_bad_input_is_exit_2_with_one_line(args: list[str]) -> None:
    code, _, text = vosc_check(*args)
    assert code == 2, text
    assert len(text.strip().splitlines()) == 1 and "Traceback" not in text


def test_check_without_connect_uses_the_built_in_mock(tmp_path: Path) -> None:
    code, doc, text = vosc_check("--json")
    assert code == 0, text
    assert doc is not None and doc["connect"].startswith("udpout://127.0.0.1:")
    assert doc["vehicle"]["params"]["MPC_ACC_HOR"] == pytest.approx(3.0)
