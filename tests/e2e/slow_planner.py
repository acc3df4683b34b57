"""`vosc fly-mission` with a planner made slow on purpose (fault injection, docs/robustness.md).

    python -m tests.e2e.slow_planner AT FOR SLEEP_S fly-mission MISSION ...

From mission time AT (s) for FOR s every plan() call takes SLEEP_S s longer (a sleep after
the real decision, so the decision itself is unchanged). The rest of the arguments go to
the `vosc` CLI unchanged.
"""

from __future__ import annotations

import sys
import time

import vosc_mission.planners as planners


class SlowPlanner:
    def __init__(self, inner, at: float, duration: float, sleep_s: float) -> None:
        self.inner, self.at, self.until, self.sleep_s = inner, at, at + duration, sleep_s

    def __getattr__(self, name):  # route, limits, ... of the real planner
        return getattr(self.inner, name)

    def plan(self, t, position, velocity, obstacles):
        decision = self.inner.plan(t, position, velocity, obstacles)
        if self.at <= t < self.until:
            time.sleep(self.sleep_s)
        return decision


def main() -> None:
    at, duration, sleep_s = (float(x) for x in sys.argv[1:4])
    real = planners.make_planner
    planners.make_planner = lambda name, mission: SlowPlanner(real(name, mission), at, duration, sleep_s)
    from vosc_mission.cli import app

    app(args=sys.argv[4:], prog_name="vosc")


if __name__ == "__main__":
    main()
