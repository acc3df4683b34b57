"""What `vosc fly-mission` tells the user while it flies, through the real MAVSDK on the mock
(each test its own ports): a plain line per phase without a terminal, nothing with
--quiet, and one line naming the fix for a route PX4's limits leave unflyable.

The two flights print their setpoint figures (the service's interval jitter, with and
without the status reporting); they are measured, not asserted (the machine is shared).
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest

from tests.e2e.test_fly_mission import MISSION, VOSC, mock_states, run, setpoint_figures
from vosc_mission.service.status import PHASES, ctrl_c_notice
from vosc_mission.vehicle.mock.process import start_mock

pytestmark = pytest.mark.e2e

PREFIX = "vosc fly-mission: "


def _figures(log: Path, status: str) -> None:
    summary = json.loads((log / "summary.json").read_text())
    figures = {"status": status, **setpoint_figures(log / "vehicle", 50.0),
               "service_jitter": summary["interval_jitter"]}
    print(f"\nfly-mission status e2e figures ({status}):", json.dumps(figures))


def test_without_a_terminal_each_phase_gets_a_plain_line(tmp_path: Path) -> None:
    log = tmp_path / "log"
    proc = run([*VOSC, "fly-mission", str(MISSION), "--log", str(log)])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "\r" not in proc.stderr and "\x1b" not in proc.stderr
    status = [ln[len(PREFIX):] for ln in proc.stderr.splitlines() if ln.startswith(PREFIX)]
    phases = list(dict.fromkeys(ln.split(" | ")[0] for ln in status
                                if ln.split(" | ")[0] in PHASES))
    assert phases == list(PHASES[1:]), proc.stderr
    assert status.count(ctrl_c_notice("land")) == 1
    notice = status.index(ctrl_c_notice("land"))
    assert status[notice + 1].startswith("mission"), status  # said when the mission starts
    flying = [ln for ln in status if ln.startswith("mission | t")]
    assert any("setpoints" in ln and "Hz" in ln and "nearest crosser" in ln for ln in flying), flying
    assert "goal reached" in proc.stdout  # the result lines are unchanged
    _figures(log, "plain lines")


def test_quiet_prints_no_status(tmp_path: Path) -> None:
    log = tmp_path / "log"
    proc = run([*VOSC, "fly-mission", str(MISSION), "--log", str(log), "--quiet"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert PREFIX not in proc.stderr and "Ctrl-C" not in proc.stderr, proc.stderr
    assert "goal reached" in proc.stdout
    _figures(log, "quiet")


def test_a_route_px4_cannot_fly_ends_before_arming_with_one_line(tmp_path: Path) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text(textwrap.dedent("""\
        name: unflyable
        frame: local_enu
        vehicle: {max_speed: 3.0, max_accel: 3.0, body_radius: 0.3, sensing_range: 8.0}
        route:
          - [0, 0, 2.5]
          - [10, 0, 2.5]
        """))
    vehicle = tmp_path / "vehicle"
    with start_mock(log=str(vehicle), extra_args=["--bind", "127.0.0.1:0",
                                                  "--param", "MPC_XY_VEL_MAX=0.1"]) as mock:
        proc = run([sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(mission),
                    "--connect", f"udpout://127.0.0.1:{mock.mavlink_port}",
                    "--tracks", "udp://127.0.0.1:0", "--log", str(tmp_path / "log"), "--quiet"],
                   timeout=90)
    assert proc.returncode == 11, proc.stdout + proc.stderr
    ours = [ln for ln in proc.stderr.splitlines() if ln.startswith(PREFIX)]
    assert ours == [f"{PREFIX}mission {mission}: PX4's limits leave 0.10 m/s along leg 1 "
                    "(MPC_XY_VEL_MAX 0.1, under 0.3 m/s): raise it (exit 11)"], proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert all(s.startswith("armed=False") for s in mock_states(vehicle))
