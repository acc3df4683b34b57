"""The track feed's health during the mission: silent or stale feed (end the mission),
a flood that hides the feed (brake), the receiver's counters in the log, and the nearest
known obstacle (for a takeover's report).

`FeedHealth` is mixed into service.runner.FlightService (its state lives there)."""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from vosc_mission.core.coast import clear_to_stop, predict
from vosc_mission.core.types import Obstacles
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
        nearest = self._nearest(obs, pos)
        if nearest is None:
            return {}
        return {"nearest_id": nearest[0], "clearance_m": round(nearest[1], 3)}

    def _nearest(self, obs: Obstacles, pos: np.ndarray) -> tuple[str, float] | None:
        """The obstacle of `obs` nearest to the body at `pos` and its clearance (m)."""
        if len(obs) == 0:
            return None
        c = (np.linalg.norm(obs.position - pos, axis=1) - obs.radius
             - self.mission.vehicle.body_radius)
        k = int(np.argmin(c))
        return obs.ids[k], float(c[k])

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
        """The track feed went silent after it was heard: perception lost (a coast on the
        last picture, then the end of the mission: `_coasting`)."""
        limit = self.cfg.tracks_timeout
        if limit <= 0:
            return
        last = self.intake.last_ok
        if last is None and self.intake.last_heard is not None and t > limit:
            self._perception_lost(t, now_unix, f"no current track in {t:.1f} s of mission: the "
                                  "feed arrives but every track is stale or from the future "
                                  "(sender's clock?)")
            return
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
                self._perception_lost(t, now_unix, f"no current track for {now_unix - last:.1f} s:"
                                      " the feed arrives but every track is stale or from the "
                                      "future (sender's clock?)")
            else:
                self._perception_lost(t, now_unix, f"track feed silent for {now_unix - last:.1f} s:"
                                      " perception lost")
        elif self._coast is not None:  # the feed is back before the coast ended
            self.log.event("perception_back", t, coasted_s=round(now_unix - self._coast[0], 2))
            self._coast = None

    def _perception_lost(self, t: float, now_unix: float, reason: str) -> None:
        """Begin the coast on the last obstacle picture, or end the mission at once when
        there is none seen within the track age plus the feed's time-out (or the coast is
        off)."""
        if self._coast is not None:
            return
        recent = self.cfg.track_max_age + max(self.cfg.tracks_timeout, 0.0)
        if (self._picture is None or now_unix - self._picture[0] > recent
                or self.coast_params.max_s <= 0):
            raise Abort(ExitCode.FAILED, reason)
        self._coast = (now_unix, reason)
        taken, picture = self._picture
        self.log.event("coast", t, reason=reason, obstacles=len(picture),
                       picture_age_s=round(now_unix - taken, 2))

    def _coasting(self, t: float, now_unix: float, pos: np.ndarray) -> Obstacles:
        """While coasting: the last picture predicted to now; Abort (the loss's reason)
        once the vehicle can stop where it is clear of it, or the coast is over."""
        assert self._coast is not None and self._picture is not None
        began, reason = self._coast
        taken, picture = self._picture
        p = self.coast_params
        now = predict(picture, now_unix - taken, p)
        if clear_to_stop(now, pos, self.mission.vehicle.body_radius, p):
            raise Abort(ExitCode.FAILED, f"{reason}; ended after {now_unix - began:.1f} s on the "
                        "last tracks, clear of every one")
        if now_unix - began >= p.max_s:
            nearest = self._nearest(now, pos)
            where = "" if nearest is None else f" (nearest {nearest[0]} at clearance {nearest[1]:.2f} m)"
            raise Abort(ExitCode.FAILED, f"{reason}; ended after {p.max_s:.1f} s on the last "
                        f"tracks, not yet clear of them{where}")
        return now


    def _log_counters(self, t: float) -> None:
        now = time.monotonic()
        if now - self._last_counter_log < 1.0:
            return
        self._last_counter_log = now
        counters = dict(self.receiver.counters)
        if counters != self._last_counters:
            self._last_counters = counters
            self.log.event("track_counters", t, **counters)

