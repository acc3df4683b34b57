"""`vosc fly-mission` on PX4 SITL (SIH quadrotor), obstacles played as virtual tracks, each
flight judged from SIH's true state (tests/px4/judge.py).

Targets: goal reached with no contact and exit 0, the true speed never more than 5 % over
the mission's max_speed. A flight takes real time, so the default suite flies a
representative pair (a head-on encounter at 5 m/s; the paper's indoor room, which starts on
the ground inside a geofence); every other shipped mission flies under `-m slow`.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.px4.judge import judge_sitl
from vosc_mission.mission import load_mission

pytestmark = [pytest.mark.px4, pytest.mark.e2e]

ROOT = Path(__file__).resolve().parents[2]
SPEED_OVERSHOOT_MAX = 1.05  # true max speed / mission max_speed


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fly_on_sitl(start, mission_path: Path, instance: int, work: Path):
    """Fly `mission_path` on a fresh SITL instance; (process, verdict, summary)."""
    sitl, truth = start(instance)
    log = work / "log"
    proc = subprocess.run(
        [sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(mission_path),
         "--connect", sitl.mavsdk_url, "--tracks", f"udp://127.0.0.1:{_free_udp_port()}",
         "--virtual-obstacles", "--log", str(log), "--on-exit", "hold", "--ready-timeout", "60"],
        capture_output=True, text=True, timeout=400,
    )
    summary = json.loads((log / "summary.json").read_text())
    rows, est = truth.rows(), sitl.estimate.rows()
    for name, arr in (("truth.csv", rows), ("estimate.csv", est)):
        np.savetxt(work / name, arr, delimiter=",", fmt="%.4f", header="unix,x,y,z,vx,vy,vz",
                   comments="")
    verdict = judge_sitl(est, rows, log, load_mission(mission_path))
    (work / "verdict.json").write_text(json.dumps(verdict.as_dict(), indent=2))
    return proc, verdict, summary


def _assert_clean(proc, verdict, summary) -> None:
    detail = f"{proc.stdout}{proc.stderr}\nverdict {verdict}"
    assert proc.returncode == 0, detail
    assert verdict.goal_reached and not verdict.contact, detail
    assert verdict.speed_ratio <= SPEED_OVERSHOOT_MAX, detail
    # by SIH's truth the vehicle never rested on the ground during the mission
    assert not verdict.floor_contact, detail
    # the service's own account of the closest approach agrees in sign with the truth
    assert summary["contact"] is False, detail
    # every waypoint passed, in order, before the goal
    passed = [w for w in summary.get("waypoints", []) if w.get("status") == "passed"]
    assert len(passed) == len(summary["waypoints"]), detail
    times = [w["t_s"] for w in passed if w.get("t_s") is not None]
    assert times == sorted(times), detail


DEFAULT = [
    ("cases/head_on.yaml", 1),
    ("paper_random_indoor.yaml", 2),
]
# PX4 SITL instances 0-9 only (run-sih.sh's port scheme); tests run one after the other
# and each stops its instance, so the slow set shares them with the default pair.
SLOW = [
    ("paper_single_dynamic.yaml", 3),
    ("paper_multi_dynamic.yaml", 4),
    ("cases/converging.yaml", 8),
    ("cases/crossing.yaml", 9),
    ("cases/fast_obstacle.yaml", 0),
    ("cases/from_above.yaml", 5),
    ("cases/overtaking.yaml", 6),
    ("cases/static_cluster.yaml", 7),
    ("cases/out_and_back.yaml", 1),  # a route that comes back: waypoints passed in order
]


@pytest.mark.parametrize(("mission", "instance"), DEFAULT, ids=[m for m, _ in DEFAULT])
def test_fly_on_px4_sitl(px4_sitl, tmp_path: Path, mission: str, instance: int) -> None:
    proc, verdict, summary = fly_on_sitl(px4_sitl, ROOT / "missions" / mission, instance, tmp_path)
    _assert_clean(proc, verdict, summary)
    if load_mission(ROOT / "missions" / mission).geofence is not None:
        # SIH's downward range sensor reached the service: the room's floor was kept by it
        assert summary["range_offset_m"] is not None, summary
    # PX4's ODOMETRY reached the planner: its own position uncertainty widened the cones
    events = [json.loads(x) for x in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    own = [e for e in events if e["event"] == "own_covariance"]
    assert len(own) == 1 and 0.0 < own[0]["sigma_east_m"] < 5.0, own


@pytest.mark.slow
@pytest.mark.parametrize(("mission", "instance"), SLOW, ids=[m for m, _ in SLOW])
def test_fly_on_px4_sitl_every_mission(px4_sitl, tmp_path: Path, mission: str, instance: int) -> None:
    _assert_clean(*fly_on_sitl(px4_sitl, ROOT / "missions" / mission, instance, tmp_path))
