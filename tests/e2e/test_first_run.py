"""The first `vosc fly-mission` on a machine (an empty kernel cache): the kernels compile in
a child process while MAVSDK connects, the vehicle arms only once they are loaded (on the
ground), and the next run loads them before connecting. How long the first run takes is
measured (docs/hardware.md), not asserted. Slow: a whole cold compile (~1 min)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from tests.e2e.test_fly_mission import MISSION, VOSC
from vosc_mission import kernel_cache

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _fly(log: Path, cache: Path) -> tuple[subprocess.CompletedProcess, list[dict]]:
    proc = subprocess.run([*VOSC, "fly-mission", str(MISSION), "--log", str(log)],
                          capture_output=True, text=True, timeout=900,
                          env={**os.environ, kernel_cache.ENV_VAR: str(cache)})
    events = [json.loads(ln) for ln in (log / "events.jsonl").read_text().splitlines()]
    return proc, events


def test_the_first_run_compiles_while_it_connects_and_the_next_one_loads(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    proc, events = _fly(tmp_path / "first", cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "compiling the planner's kernels in the background" in proc.stderr
    names = [e["event"] for e in events]
    assert (names.index("connected") < names.index("planner_ready") < names.index("armed")
            < names.index("takeoff") < names.index("offboard_started")), names
    ready = events[names.index("planner_ready")]
    assert ready["failure"] is None, ready
    assert ready["compile_s"] > 0.0 and ready["waited_s"] >= 0.0
    # offboard came after the kernels were loaded: the first setpoint's unix time too
    assert events[names.index("offboard_started")]["unix"] >= ready["unix"]
    assert kernel_cache.is_warm(cache / kernel_cache.cache_key())

    proc, events = _fly(tmp_path / "second", cache)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "loading cached kernels from" in proc.stderr
    assert "planner_ready" not in [e["event"] for e in events]  # loaded before connecting
