"""The height above the ground from a downward range sensor, for the room's floor.

PX4's height estimate wanders from the truth (0.3-1.3 m on PX4 SITL's SIH quadrotor, by
its truth), so a vehicle kept above the geofence's floor by the estimate alone can sit on
the real floor. A downward range sensor (PX4 streams DISTANCE_SENSOR; SIH simulates one)
measures the height itself. Each reading gives the offset between the measured and the
estimated height at the moment it arrived; between readings the offset is carried on the
estimate's own vertical motion, which is smooth. The ground is the mission frame's z = 0
(home on the ground). Pure: times are arguments (s), heights in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RangeReading:
    """One downward range reading: distance (m) and the sensor's valid range (m), the
    estimate's height above home (m, ENU z) when it arrived, and when (monotonic s)."""

    distance_m: float
    min_m: float
    max_m: float
    estimate_height_m: float
    time: float


@dataclass(frozen=True)
class RangeParams:
    """max_age_s: a reading older than this is not used (s); max_offset_m: a reading that
    differs from the estimate by more than this is not the floor (an object below, a
    reflection) and is not used (m); max_height_m: above this the floor is far enough
    that the estimate serves (m)."""

    max_age_s: float = 0.5
    max_offset_m: float = 2.0
    max_height_m: float = 10.0


def height_offset(reading: RangeReading | None, now: float, p: RangeParams) -> float | None:
    """Measured minus estimated height (m) by a current, valid reading; None without one."""
    if reading is None or not now - reading.time <= p.max_age_s:
        return None
    d = reading.distance_m
    if not (math.isfinite(d) and math.isfinite(reading.estimate_height_m)):
        return None
    lo = reading.min_m if math.isfinite(reading.min_m) else 0.0
    hi = reading.max_m if math.isfinite(reading.max_m) else math.inf
    if not lo <= d <= min(hi, p.max_height_m):
        return None
    offset = d - reading.estimate_height_m
    return offset if abs(offset) <= p.max_offset_m else None
