"""Cubic uniform B-splines (Cox-de Boor) and the trajectories built on them.

Frame ENU, metres, seconds. Three layers:

- B-spline mathematics: `cox_de_boor` (full basis matrix by the recursion), `BSpline`
  (evaluation vectorised over parameters, derivatives as lower-degree B-splines from
  control point differences), `curvature` (|C' x C''| / |C'|^3, zero where C' = 0).
- `GlobalTrajectory.through_waypoints`: a clamped cubic B-spline interpolating the route
  (every waypoint, not only start and goal), time-parametrised by a speed profile along arc
  length so |v| <= max_speed and |a| <= max_accel; starts and ends at rest.
- `local_bspline`: a short cubic B-spline in time for replanning, from the current state
  through insertion point(s) to a rejoin point on the global trajectory, position and
  velocity continuous at both ends, duration chosen so the limits hold.

See docs/trajectories.md for the construction choices.
"""

from vosc_mission.core.bspline_basis import (
    DEGREE,
    BSpline,
    cox_de_boor,
    curvature,
    interpolating_spline,
    open_uniform_knots,
)
from vosc_mission.core.global_trajectory import GlobalTrajectory, Trajectory
from vosc_mission.core.local_trajectory import LocalTrajectory, local_bspline

__all__ = ["DEGREE", "BSpline", "GlobalTrajectory", "LocalTrajectory", "Trajectory",
           "cox_de_boor", "curvature", "interpolating_spline", "local_bspline",
           "open_uniform_knots"]
