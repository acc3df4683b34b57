"""The paper's baseline planner: plain global B-spline tracking, no avoidance.

`BsplineFollower(route, limits, params)` (name "bspline") shares the progress-based
tracking and the output limits of the VOSC planner (see core.planner._Base).
"""

from __future__ import annotations

from vosc_mission.core.planner import BsplineFollower

__all__ = ["BsplineFollower"]
