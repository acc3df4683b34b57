"""`--live`: `vosc simulate` and `vosc fly-mission` serve the Foxglove WebSocket protocol on
loopback; a client speaking it (websockets) subscribes to the scene and gets the vehicle
and the mission's obstacles at their radius while the run goes on."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from tests.e2e.live_client import free_tcp_port, receive_scenes  # noqa: E402

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]


def _check_scene(scenes: list[dict], mission: Path) -> None:
    spec = yaml.safe_load(mission.read_text())
    radius = {o["id"]: o["radius"] for o in spec["obstacles"]}
    for scene in scenes:
        ents = {e["id"]: e for e in scene["entities"]}
        assert "vehicle" in ents and ents["vehicle"]["spheres"] and ents["vehicle"]["arrows"]
    last = {e["id"]: e for e in scenes[-1]["entities"]}
    drawn = {k.split("/", 1)[1]: e for k, e in last.items() if k.startswith("obstacle/")}
    assert drawn and set(drawn) <= set(radius)
    for oid, e in drawn.items():
        real, inflated = e["spheres"]
        assert abs(real["size"]["x"] - 2 * radius[oid]) < 1e-6  # the mission's radius
        assert inflated["size"]["x"] > real["size"]["x"]  # the planner's R~


def _run_live(args: list[str], port: int, topics: tuple[str, ...], want: int,
              timeout: float) -> tuple[dict[str, list[dict]], subprocess.CompletedProcess]:
    proc = subprocess.Popen([sys.executable, "-m", "vosc_mission.cli", *args, "--live",
                             "--live-port", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        got = asyncio.run(receive_scenes(port, topics, want, timeout))
        out, err = proc.communicate(timeout=timeout + 120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return got, subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_simulate_live_serves_the_scene(tmp_path: Path) -> None:
    mission = ROOT / "missions" / "cases" / "crossing.yaml"
    port = free_tcp_port()
    got, done = _run_live(["simulate", str(mission), "--out", str(tmp_path), "--quiet"], port,
                          ("/scene", "/scene/global", "/vehicle/state"), want=15, timeout=60)
    assert done.returncode == 0, done.stderr
    assert f"ws://127.0.0.1:{port}" in done.stderr
    _check_scene(got["/scene"], mission)
    assert got["/scene/global"][0]["entities"][0]["id"] == "global"  # latched: sent again
    assert len(got["/vehicle/state"]) >= 4 * len(got["/scene"]) - 10  # 50 Hz against 10 Hz
    assert (tmp_path / "flight.mcap").stat().st_size > 0


def test_fly_mission_live_serves_the_scene(tmp_path: Path) -> None:
    mission = ROOT / "tests" / "data" / "fly_e2e.yaml"
    port = free_tcp_port()
    got, done = _run_live(["fly-mission", str(mission), "--log", str(tmp_path / "log"),
                           "--quiet"], port, ("/scene", "/planner/decision"), want=20,
                          timeout=150)
    assert done.returncode == 0, done.stderr
    _check_scene(got["/scene"], mission)
    assert {d["mode"] for d in got["/planner/decision"]} & {"track", "avoid"}


def test_a_taken_port_is_one_line_and_exit_2(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "vosc_mission.cli", "simulate",
                               str(ROOT / "missions" / "cases" / "crossing.yaml"), "--live",
                               "--live-port", str(port)], capture_output=True, text=True,
                              timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--live" in lines[0] and str(port) in lines[0], done.stderr
