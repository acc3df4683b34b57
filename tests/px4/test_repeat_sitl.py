"""The head-on case flown on PX4 SITL ten times in a row: no false takeover, goal each time.

Each flight starts its own SITL instance (tests/px4/repeat.py); the offboard confirmation
delay (`confirmed_after_s`) of each is printed. ~15 min: `-m slow` only. The same as
`python -m tests.px4.repeat --out DIR --instance 9 --runs 10`.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.px4.repeat import HEAD_ON, fly_once
from tests.px4.sitl import SKIP_REASON, sitl_dir

pytestmark = [pytest.mark.px4, pytest.mark.e2e, pytest.mark.slow]

RUNS = 10
INSTANCE = 9


def test_head_on_ten_times_without_a_false_takeover(tmp_path: Path) -> None:
    if sitl_dir() is None:
        pytest.skip(SKIP_REASON)
    runs = []
    for i in range(RUNS):
        r = fly_once(HEAD_ON, tmp_path / f"run-{i:02d}", INSTANCE)
        print(json.dumps(r))
        runs.append(r)
    assert all(not r["takeover"] for r in runs), runs
    assert all(r["exit"] == 0 and r["goal"] for r in runs), runs
    assert all(r["confirmed_after_s"] is not None for r in runs), runs
