"""`vosc bench paper`'s progress: runs done / total and the time left (pure formatting)."""

from __future__ import annotations

import io

from vosc_mission.commands.bench import Progress, progress_line

ROW = {"experiment": "exp3-random", "planner": "vosc", "obstacles": 8, "seed": 3,
       "success": "1", "contact": "0", "end_reason": "goal"}


def test_progress_line_says_done_total_and_time_left() -> None:
    assert progress_line(132, 528, 5.0, ROW) == (
        "[132/528  25 %    5.0 s, ~15 s left] exp3-random vosc n=8 seed=3: ok")
    contact = {**ROW, "success": "0", "contact": "1"}
    assert progress_line(528, 528, 20.0, contact).endswith(": CONTACT")
    assert "~0 s left" in progress_line(528, 528, 20.0, contact)


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_ok_runs_share_one_line_and_failures_stay() -> None:
    out = Tty()
    show = Progress(out)
    show("[1/3] a: ok", True)
    show("[2/3] b: CONTACT", False)
    show("[3/3] c: ok", True)
    show.end()
    assert out.getvalue() == ("\r[1/3] a: ok\x1b[K\r[2/3] b: CONTACT\x1b[K\n"
                              "\r[3/3] c: ok\x1b[K\n")
    plain = io.StringIO()
    show = Progress(plain)
    show("[1/2] a: ok", True)
    show("[2/2] b: ok", True)
    show.end()
    assert plain.getvalue() == "[1/2] a: ok\n[2/2] b: ok\n"
