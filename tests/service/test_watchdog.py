"""The loop watchdog sleeps until its brake deadline instead of polling, and still brakes,
holds and recovers as before."""

from __future__ import annotations

import time

from vosc_mission.service.watchdog import LoopWatchdog


def _until(pred, limit_s: float) -> bool:
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


def test_regular_kicks_never_brake_and_wake_it_rarely() -> None:
    actions: list[str] = []
    dog = LoopWatchdog(lambda: actions.append("brake"), lambda: actions.append("hold"),
                       brake_after=0.1, hold_after=1.0)
    checks = []
    check = dog._check
    dog._check = lambda: checks.append(1) or check()  # type: ignore[method-assign]
    dog.start()
    dog.arm()
    try:
        for _ in range(50):  # 0.5 s of kicks every 10 ms
            dog.kick()
            time.sleep(0.01)
    finally:
        dog.stop()
    assert actions == []
    # a poll every 5 ms would have looked ~100 times; the deadline sleep looks ~5 times
    assert len(checks) <= 25, len(checks)


def test_a_stall_brakes_then_holds_and_a_recovery_rearms_the_brake() -> None:
    actions: list[str] = []
    dog = LoopWatchdog(lambda: actions.append("brake"), lambda: actions.append("hold"),
                       brake_after=0.05, hold_after=0.4)
    dog.start()
    dog.arm()
    try:
        dog.kick()
        assert _until(lambda: actions == ["brake"], 1.0)
        dog.kick()  # the loop is back
        for _ in range(10):
            dog.kick()
            time.sleep(0.01)
        assert actions == ["brake"]
        # stalls again right after recovering: braked again, then Hold
        assert _until(lambda: actions == ["brake", "brake"], 1.0), actions
        assert _until(lambda: dog.held, 2.0)
        assert actions == ["brake", "brake", "hold"]
        assert dog.brakes == 2
    finally:
        dog.stop()
