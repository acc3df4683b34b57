"""The first run on a machine: the kernels compile in a child process while the flight
connects and takes off, and offboard waits for them (service.sequence, against the
in-process fake vehicle and a stand-in for the child); `vosc compile --steps` refuses an
unknown group in one line."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

from tests.fakes import MISSION_YAML, FakeLink, GoalPlanner
from vosc_mission.kernel_cache import STEP_GROUPS
from vosc_mission.mission import load_mission
from vosc_mission.service.config import ExitCode, ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService


class SlowBuild:
    """A KernelBuild whose child exits `polls` polls after the takeoff is done."""

    def __init__(self, link: FakeLink, polls: int, failure: str = "") -> None:
        self.link, self.polls, self._failure = link, polls, failure
        self.loaded_in_mode: str | None = None
        self.polled = 0

    def done(self) -> bool:
        if self.link.mode == "HOLD" and self.link.in_air:  # PX4 holds after the takeoff
            self.polled += 1
        return self.polled > self.polls

    def seconds(self) -> float:
        return 1.5

    def failure(self) -> str:
        return self._failure if self.done() else ""

    async def load(self) -> None:
        assert self.done()
        self.loaded_in_mode = self.link.mode


def _fly(tmp_path: Path, build: SlowBuild, link: FakeLink):
    path = tmp_path / "m.yaml"
    path.write_text(MISSION_YAML)
    receiver = TrackReceiver("127.0.0.1", 0)
    receiver.bind()
    config = ServiceConfig(connect_url="udpout://127.0.0.1:1", log_dir=tmp_path / "log",
                           on_exit="hold")

    async def main():
        service = FlightService(load_mission(path), config, link, receiver,
                                GoalPlanner([4, 0, 1]), FlightLog(tmp_path / "log"))
        service.kernel_build = build
        try:
            return await service.run()
        finally:
            await link.close()

    result = asyncio.run(main())
    events = [json.loads(ln) for ln in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    return result, [e["event"] for e in events], events


def test_offboard_waits_for_the_kernels_compiling_in_the_background(tmp_path: Path) -> None:
    link = FakeLink()
    build = SlowBuild(link, polls=10)
    result, names, events = _fly(tmp_path, build, link)
    assert result.code == ExitCode.OK, result.reason
    assert build.polled > 10 and build.loaded_in_mode == "HOLD"  # loaded before offboard
    assert names.index("takeoff_done") < names.index("planner_ready") < names.index(
        "offboard_started")
    ready = events[names.index("planner_ready")]
    assert ready["failure"] is None and ready["waited_s"] > 0.0
    assert link.commands.index("takeoff") < link.commands.index("offboard_start")


def test_a_failed_background_compile_still_loads_before_offboard(tmp_path: Path) -> None:
    link = FakeLink()
    build = SlowBuild(link, polls=0, failure="exit 1: MemoryError")
    result, names, events = _fly(tmp_path, build, link)
    assert result.code == ExitCode.OK, result.reason
    assert build.loaded_in_mode == "HOLD"
    assert events[names.index("planner_ready")]["failure"] == "exit 1: MemoryError"
    assert names.index("planner_ready") < names.index("offboard_started")


def test_compile_refuses_an_unknown_step_group_in_one_line() -> None:
    proc = subprocess.run([sys.executable, "-m", "vosc_mission.cli", "compile", "--steps", "all"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("vosc compile: --steps: expected one of "
                                   f"{', '.join(STEP_GROUPS)}, got 'all'")
