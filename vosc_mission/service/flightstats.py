"""The flight's summary statistics (summary.json of the flight log): setpoint rate and
jitter, decision times, track-to-setpoint latency, counters, clearance, waypoints.

`FlightStats` is mixed into service.runner.FlightService (its state lives there)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vosc_mission.service.config import ExitCode
from vosc_mission.service.flightlog import stats_ms

STATS_WINDOW = 1 << 18  # samples kept for the summary statistics (~1.5 h of setpoints at 50 Hz)


class FlightStats:
    """The summary at the end of a flight."""

    def _summary(self, code: ExitCode, reason: str) -> dict[str, Any]:
        sends = np.fromiter(self._send_times, float)
        intervals = np.diff(sends) if sends.size > 1 else np.zeros(0)
        out: dict[str, Any] = {
            "mission": self.mission.name,
            "log_dir": str(self.log.dir),
            "exit_code": int(code),
            "outcome": code.name.lower(),
            "reason": reason,
            "goal_reached": self._goal,
            "mission_time_s": round(self._mission_t() or 0.0, 3),
            "setpoints": self._sent_total,
            "rate_hz_asked": self.cfg.rate_hz,
            "rate_hz": round(float((sends.size - 1) / (sends[-1] - sends[0])), 3) if sends.size > 2 else None,
            "interval": stats_ms(intervals),
            "interval_jitter": stats_ms(np.abs(intervals - self.period)),
            "pulled_setpoints": self._pulled,
            "track_setpoints": self._track_sends,
            "grid_shift_ms": round(self._shifted * 1e3, 3),
            "late_slots": self._late,
            "decision": stats_ms(np.fromiter(self._plan_all, float)),
            "track_to_setpoint": stats_ms(np.fromiter(self._latencies, float)),
            "tracks": dict(self.receiver.counters),
            "tracks_log_suppressed": self.log.tracks_suppressed,
            "events": dict(self._events),
            "watchdog_brakes": self.watchdog.brakes,
            "watchdog_hold": self.watchdog.held,
            "goal_rule": self.arrival.how,
            "virtual_obstacles": 0 if self.virtual is None else len(self.virtual),
            # downward range height minus the estimate's, min and max (m; None: no range)
            "range_offset_m": (None if self._range_offsets is None
                               else [round(x, 3) for x in self._range_offsets]),
            "waypoints": self.route_monitor.records(),
        }
        out.update(self.clearance.summary())
        return out

