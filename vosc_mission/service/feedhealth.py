"""The track feed's health during the mission: silent or stale feed (end the mission),
a flood that hides the feed (brake), the receiver's counters in the log, and the nearest
known obstacle (for a takeover's report).

`FeedHealth` is mixed into service.runner.FlightService (its state lives there)."""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from vosc_mission.service.config import ExitCode
from vosc_mission.service.outcome import Abort
from vosc_mission.service.virtual import merge

log = logging.getLogger("vosc_mission.service.runner")


class FeedHealth:
    """Checks of the track feed, run by the setpoint loop."""

    def _nearest_now(self, pos: np.ndarray) -> dict[str, Any]:
        """The nearest known obstacle (tracks and virtual) and its clearance now, or {}."""
        t = self._mission_t() or 0.0
        obs = self.table.obstacles(time.time())
        if self.virtual is not None:
            obs = merge(obs, self.virtual.world.at(t))
        if len(obs) == 0:
            return {}
        c = (np.linalg.norm(obs.position - pos, axis=1) - obs.radius
             - self.mission.vehicle.body_radius)
        k = int(np.argmin(c))
        return {"nearest_id": obs.ids[k], "clearance_m": round(float(c[k]), 3)}

    def _feed_degraded(self, now_unix: float) -> bool:
        """The kernel is dropping datagrams (a flood) and the feed's own messages stopped
        coming through: the obstacle picture may be missing something, so brake."""
        last = self.intake.last_ok
        return (
            last is not None
            and now_unix - self.receiver.kernel_drops_at < 0.5
            and now_unix - last > self.cfg.degraded_gap
        )

    def _check_feed(self, t: float, now_unix: float) -> None:
        """The track feed went silent after it was heard: perception lost, end the mission."""
        limit = self.cfg.tracks_timeout
        if limit <= 0:
            return
        last = self.intake.last_ok
        if last is None and self.intake.last_heard is not None and t > limit:
            raise Abort(ExitCode.FAILED, f"no current track in {t:.1f} s of mission: the feed arrives "
                        "but every track is stale or from the future (sender's clock?)")
        if last is None:
            if t > limit and not self._feed_warned:
                self._feed_warned = True
                log.warning("no track feed on udp://%s:%d: flying without obstacle tracks",
                            self.receiver.host, self.receiver.port)
                self.log.event("no_track_feed", t)
            return
        if now_unix - last > limit:
            heard = self.intake.last_heard
            if heard is not None and now_unix - heard <= limit:
                raise Abort(ExitCode.FAILED, f"no current track for {now_unix - last:.1f} s: the feed "
                            "arrives but every track is stale or from the future (sender's clock?)")
            raise Abort(ExitCode.FAILED, f"track feed silent for {now_unix - last:.1f} s: perception lost")


    def _log_counters(self, t: float) -> None:
        now = time.monotonic()
        if now - self._last_counter_log < 1.0:
            return
        self._last_counter_log = now
        counters = dict(self.receiver.counters)
        if counters != self._last_counters:
            self._last_counters = counters
            self.log.event("track_counters", t, **counters)

