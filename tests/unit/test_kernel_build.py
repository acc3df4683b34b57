"""The first run on a machine: the kernels compile in a child process while the flight
connects, and arming waits for them (service.sequence, against the
in-process fake vehicle and a stand-in for the child); `vosc compile --steps` refuses an
unknown group in one line; the step groups compile what the decision kernels call (slow:
a cold compile)."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fakes import MISSION_YAML, FakeLink, GoalPlanner
from vosc_mission.kernel_cache import ENV_VAR, STEP_GROUPS, _step_signatures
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
        self.loaded_armed: bool | None = None
        self.polled = 0

    def done(self) -> bool:
        if not self.link.armed and not self.link.in_air:  # waited for on the ground
            self.polled += 1
        return self.polled > self.polls

    def seconds(self) -> float:
        return 1.5

    def failure(self) -> str:
        return self._failure if self.done() else ""

    async def load(self) -> None:
        assert self.done()
        self.loaded_in_mode = self.link.mode
        self.loaded_armed = self.link.armed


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


def test_arming_waits_for_the_kernels_compiling_in_the_background(tmp_path: Path) -> None:
    link = FakeLink()
    build = SlowBuild(link, polls=10)
    result, names, events = _fly(tmp_path, build, link)
    assert result.code == ExitCode.OK, result.reason
    # loaded on the ground, before arming: nothing hovers unprotected while they compile
    assert build.polled > 10 and build.loaded_in_mode == "HOLD" and build.loaded_armed is False
    assert names.index("planner_ready") < names.index("armed") < names.index(
        "offboard_started")
    ready = events[names.index("planner_ready")]
    assert ready["failure"] is None and ready["waited_s"] > 0.0
    assert link.commands.index("arm") < link.commands.index("takeoff")


def test_a_failed_background_compile_still_loads_before_arming(tmp_path: Path) -> None:
    link = FakeLink()
    build = SlowBuild(link, polls=0, failure="exit 1: MemoryError")
    result, names, events = _fly(tmp_path, build, link)
    assert result.code == ExitCode.OK, result.reason
    assert build.loaded_in_mode == "HOLD" and build.loaded_armed is False
    assert events[names.index("planner_ready")]["failure"] == "exit 1: MemoryError"
    assert names.index("planner_ready") < names.index("armed")


def test_compile_refuses_an_unknown_step_group_in_one_line() -> None:
    proc = subprocess.run([sys.executable, "-m", "vosc_mission.cli", "compile", "--steps", "all"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("vosc compile: --steps: expected one of "
                                   f"{', '.join(STEP_GROUPS)}, got 'all'")


HEAD_START = """
import json
from numba.core import event
from vosc_mission import kernel_cache
from vosc_mission.core import kernel_jit
from vosc_mission.core.vosc import warm_up

kernel_cache.configure()
for group in kernel_cache.STEP_GROUPS:
    kernel_cache.compile_steps(group)
warm_up("tracking")
ours = {id(d) for d in kernel_jit.kernels()}
compiled = []
class Seen(event.Listener):
    def on_start(self, ev):
        d = ev.data["dispatcher"]
        if id(d) in ours:
            compiled.append(d.py_func.__name__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Seen())
warm_up()
print(json.dumps(compiled))
"""


@pytest.mark.slow
def test_the_step_groups_compile_what_the_decision_kernels_call(tmp_path: Path) -> None:
    """After both step groups, the decision kernels compile without compiling any step
    again: the groups' argument types are those the kernels pass (a cold compile)."""
    proc = subprocess.run([sys.executable, "-c", HEAD_START], capture_output=True, text=True,
                          timeout=900, check=True, cwd=Path(__file__).resolve().parents[2],
                          env={**os.environ, ENV_VAR: str(tmp_path)})
    compiled = json.loads(proc.stdout.strip().splitlines()[-1])
    steps = {d.py_func.__name__ for g in STEP_GROUPS for d, _ in _step_signatures(g)}
    assert {"avoid_kernel", "decide_kernel"} <= set(compiled)
    assert not steps & set(compiled), sorted(steps & set(compiled))
