"""The loop watchdog: a thread that stops the vehicle when the planning loop stalls.

MAVSDK re-sends the last setpoint every 50 ms on its own, so a hung planner would keep the
vehicle flying its last velocity and PX4's offboard-loss failsafe would never fire. The
loop calls `kick()` after every setpoint; if no kick comes for `brake_after` seconds the
watchdog sends a zero-velocity setpoint itself, and after `hold_after` seconds it switches
the vehicle to Hold. Both act from this thread, so they work while the event loop is stuck.
The thread sleeps until the brake deadline counted from the last kick (a kick does not
wake it; it looks again then and sleeps on): about 1/brake_after wake-ups a second instead
of a poll every `period`, each of which took the GIL from the event loop. Once it braked it
polls every `period` until Hold or the loop's recovery.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)


class LoopWatchdog:
    """Brake after `brake_after` s without a kick, Hold after `hold_after` s (monotonic)."""

    def __init__(self, brake: Callable[[], None], hold: Callable[[], None],
                 brake_after: float, hold_after: float,
                 on_event: Callable[[str, dict], None] | None = None,
                 period: float = 0.005) -> None:
        # period (s): the shortest sleep, and the sleep while not watching
        self._brake, self._hold = brake, hold
        self.brake_after, self.hold_after = brake_after, hold_after
        self._on_event = on_event
        self._period = period
        self._last_kick = time.monotonic()
        self._armed = False
        self._braked = False
        self.held = False  # set once the watchdog has switched the vehicle to Hold
        self.brakes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="vosc-watchdog", daemon=True)
        self._thread.start()

    def arm(self) -> None:
        """Start watching (from the first offboard setpoint on)."""
        self._last_kick = time.monotonic()
        self._armed = True

    def disarm(self) -> None:
        """Stop watching (the loop is handing the vehicle back: hold/land sequence)."""
        self._armed = False

    def kick(self) -> None:
        self._last_kick = time.monotonic()
        if self._braked:
            self._braked = False
            self._event("watchdog_recovered", {})

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _event(self, name: str, fields: dict) -> None:
        if self._on_event is not None:
            try:
                self._on_event(name, fields)
            except Exception:  # the watchdog must outlive a broken log
                log.exception("watchdog event handler failed")

    def _run(self) -> None:
        wait = self._period
        while not self._stop.wait(wait):
            wait = self._check()

    def _check(self) -> float:
        """Brake or hold when the loop stalled; the s to sleep until the next deadline."""
        if not self._armed or self.held:
            return self._period
        stalled = time.monotonic() - self._last_kick
        self._act(stalled)
        if self.held or self._braked:  # braked: watch closely for Hold and for the recovery
            return self._period
        return max(self.brake_after - stalled, 0.2 * self._period)

    def _act(self, stalled: float) -> None:
        if stalled > self.brake_after and not self._braked:
            self._braked = True
            self.brakes += 1
            try:
                self._brake()
            except Exception as exc:
                log.error("watchdog brake failed: %s", exc)
            log.warning("planning loop stalled %.0f ms: braking", stalled * 1e3)
            self._event("watchdog_brake", {"stalled_ms": round(stalled * 1e3, 1)})
        if stalled > self.hold_after and not self.held:
            self.held = True
            log.error("planning loop stalled %.2f s: switching to Hold", stalled)
            self._event("watchdog_hold", {"stalled_s": round(stalled, 3)})
            try:
                self._hold()
            except Exception as exc:
                log.error("watchdog hold failed: %s", exc)
                self._event("watchdog_hold_failed", {"error": str(exc)})
