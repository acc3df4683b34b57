"""Compiled blocked-route scan (numba) of the planner's reference
(`VoscPlanner._past_blockage`): which look-ahead points of the global trajectory lie
inside an obstacle's inflated radius. ENU, m.
"""

from __future__ import annotations

from vosc_mission.core.kernel_jit import kernel


@kernel
def _point_blocked(pos, i, centres, radius, extra) -> bool:
    x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
    for j in range(centres.shape[0]):
        dx, dy, dz = x - centres[j, 0], y - centres[j, 1], z - centres[j, 2]
        r = radius[j] + extra
        if (dx * dx + dz * dz) + dy * dy < r * r:  # summed as np.einsum sums a 3-row
            return True
    return False


@kernel
def past_blockage_k(pos, i0, stop, step, centres, radius, extra, lead) -> int:
    """Index k into the look-ahead points pos[i0:stop:step] (m) of the first clear point
    after a blocked stretch that starts within the first `lead` + 1 points (the last
    point when none is clear), or -1 when none of those starts a blockage. A point is
    blocked within radius + extra (m) of an obstacle centre (N, 3) m."""
    n_pts = (stop - i0 + step - 1) // step
    first = -1
    for k in range(min(lead, n_pts - 1) + 1):
        if _point_blocked(pos, i0 + k * step, centres, radius, extra):
            first = k
            break
    if first < 0:
        return -1
    for k in range(first + 1, n_pts):
        if not _point_blocked(pos, i0 + k * step, centres, radius, extra):
            return k
    return n_pts - 1
