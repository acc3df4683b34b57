"""Geodetic <-> local ENU about a home position (WGS84, through pymap3d).

A geodetic point is [latitude deg, longitude deg, altitude m above home], the way
QGroundControl's relative-altitude mission items and PX4's mission altitudes are given.
Its local ENU point is:

- x east, y north (m): `pymap3d.geodetic2enu` of the point at ellipsoid height
  home_alt + altitude, on the WGS84 tangent plane at home (exact, any distance);
- z up (m): the altitude above home itself, as PX4 flies it (PX4's local z is the
  altitude difference from its reference), not the tangent-plane up, which falls below
  it by about d^2 / (2 R): 0.08 m at 1 km, 7.8 m at 10 km.

PX4's own local frame projects latitude/longitude on a sphere of radius 6371 km
(azimuthal equidistant); against WGS84 its horizontal scale differs by up to 0.6 %
(latitude-dependent), a property of PX4, not of this conversion. `to_enu` and
`from_enu` are inverse to 1e-5 m or better within 100 km (measured: 1.2e-6 m;
`to_enu` rounds to the micrometre).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pymap3d

MAX_HOME_ALT = 1e4  # m, |home altitude| (the highest and lowest ground lie within it)

_ITERATIONS = 8  # from_enu: fixed-point steps on the tangent-plane up (converges in 2-3)


def to_enu(llh: np.ndarray, home: np.ndarray) -> np.ndarray:
    """(N, 3) [lat deg, lon deg, alt m above home] -> (N, 3) ENU m about home."""
    llh = np.asarray(llh, float).reshape(-1, 3)
    lat0, lon0, h0 = (float(c) for c in home)
    e, n, _ = pymap3d.geodetic2enu(llh[:, 0], llh[:, 1], h0 + llh[:, 2], lat0, lon0, h0)
    enu = np.column_stack([np.asarray(e, float), np.asarray(n, float), llh[:, 2]])
    return np.round(enu, 6) + 0.0  # to the micrometre (no 1e-11 residues in written files)


def from_enu(enu: np.ndarray, home: np.ndarray) -> np.ndarray:
    """(N, 3) ENU m about home -> (N, 3) [lat deg, lon deg, alt m above home] (inverse of to_enu)."""
    enu = np.asarray(enu, float).reshape(-1, 3)
    lat0, lon0, h0 = (float(c) for c in home)
    east, north, alt = enu[:, 0], enu[:, 1], enu[:, 2]
    # Find the tangent-plane up u such that the point (east, north, u) lies at ellipsoid
    # height h0 + alt; d(height)/du = cos(angle from home), so the iteration converges fast.
    up = alt - (east**2 + north**2) / (2.0 * 6.371e6)
    for _ in range(_ITERATIONS):
        lat, lon, h = pymap3d.enu2geodetic(east, north, up, lat0, lon0, h0)
        miss = (h0 + alt) - np.asarray(h, float)
        up = up + miss
        if float(np.max(np.abs(miss), initial=0.0)) < 1e-9:
            break
    lat, lon, _ = pymap3d.enu2geodetic(east, north, up, lat0, lon0, h0)
    lon = (np.asarray(lon, float) + 180.0) % 360.0 - 180.0
    return np.column_stack([np.asarray(lat, float), lon, alt])


# ------------------------------------------------ mission files (`frame: geodetic`)
# Called by the one mission parser (vosc_mission.mission) with its validator `v`, whose
# failures are one-line MissionErrors naming the file, the field and the value.


def check_lat_lon(v: Any, llh: np.ndarray, path: str) -> None:
    """Refuse a latitude outside (-90, 90) deg (east is undefined at a pole) or a longitude
    outside [-180, 180] deg."""
    if not -90.0 < llh[0] < 90.0:
        raise v.fail(path + "[0]", f"latitude must be in (-90, 90) deg, got {llh[0]:g}")
    if not -180.0 <= llh[1] <= 180.0:
        raise v.fail(path + "[1]", f"longitude must be in [-180, 180] deg, got {llh[1]:g}")


def parse_home(v: Any, value: Any, required: bool) -> np.ndarray | None:
    """`home: [lat deg, lon deg, alt m]`, the geodetic position of the local origin."""
    if value is None:
        if required:
            raise v.fail("home", "missing required field (frame geodetic needs the home "
                         "position [lat deg, lon deg, alt m] to convert its positions about)")
        return None
    home = v.vector(value, "home", 1e9, "")
    check_lat_lon(v, home, "home")
    if abs(home[2]) > MAX_HOME_ALT:
        raise v.fail("home[2]", f"altitude must be within +-{MAX_HOME_ALT:g} m, got {home[2]:g}")
    home.setflags(write=False)
    return home


def document_to_local(v: Any, d: dict[str, Any], home: np.ndarray) -> dict[str, Any]:
    """A copy of a mission document with the route's and the obstacles' positions, given as
    [lat deg, lon deg, alt m above home], converted to local ENU m about home (to_enu).

    Velocities and boxes (geofence, random_obstacles.bounds) are local ENU m about home
    already. Anything malformed is left to the parser's usual checks, except the geodetic
    values themselves (latitude, longitude, distance from home), refused here."""
    from vosc_mission.mission_model import MAX_COORD, MAX_OBSTACLES, MAX_WAYPOINTS

    items = v.listing(d["route"], "route", MAX_WAYPOINTS)
    obstacles = d.get("obstacles")
    if isinstance(obstacles, list):
        obstacles = v.listing(obstacles, "obstacles", MAX_OBSTACLES)
    else:
        obstacles = None  # absent, or not a list: the parser refuses it
    slots: list[tuple[str, Any]] = []  # (field path, geodetic value), in document order
    for i, item in enumerate(items):
        if isinstance(item, dict):
            if "position" in item:
                slots.append((f"route[{i}].position", item["position"]))
        else:
            slots.append((f"route[{i}]", item))
    for i, item in enumerate(obstacles or []):
        if isinstance(item, dict) and "position" in item:
            slots.append((f"obstacles[{i}].position", item["position"]))
    llh = np.array([v.vector(val, path, MAX_COORD, "") for path, val in slots]).reshape(-1, 3)
    for (path, _), point in zip(slots, llh, strict=True):
        check_lat_lon(v, point, path)
    enu = to_enu(llh, home)
    far = np.max(np.abs(enu), axis=1, initial=0.0) > MAX_COORD
    if far.any():
        k = int(np.argmax(far))
        raise v.fail(slots[k][0], f"{llh[k].tolist()} is {np.linalg.norm(enu[k, :2]):.4g} m "
                     f"from home (beyond {MAX_COORD:g} m)")
    local = iter(enu.tolist())

    def swap(item: Any) -> Any:
        if isinstance(item, dict):
            return {**item, "position": next(local)} if "position" in item else item
        return next(local)

    out = dict(d)
    out["route"] = [swap(item) for item in items]
    if obstacles is not None:
        out["obstacles"] = [swap(o) if isinstance(o, dict) else o for o in obstacles]
    return out
