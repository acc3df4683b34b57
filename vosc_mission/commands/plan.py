"""Bodies of `vosc import-plan` and `vosc export-plan` (cli.py stays a thin typer shell).

Each returns the exit code: 0 written, 2 bad input (one line on stderr naming the file,
the field and the value). The written file's path and what it holds go to stdout; what
was skipped from a plan goes to stderr, a line each.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

from vosc_mission.exit_codes import ExitCode


def _fail(message: str) -> int:
    print(message, file=sys.stderr)
    return ExitCode.BAD_INPUT


def parse_home(text: str | None) -> tuple[float, float, float] | None:
    """'LAT,LON,ALT' (deg, deg, m) -> a tuple; None passes. Raises ValueError (one line)."""
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise ValueError(f"--home: must be LAT,LON,ALT (degrees, degrees, metres), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--home: not three numbers: {text!r}") from None
    if not all(math.isfinite(x) for x in (lat, lon, alt)):
        raise ValueError(f"--home: must be finite numbers, got {text!r}")
    if not -90.0 < lat < 90.0:
        raise ValueError(f"--home: latitude must be in (-90, 90) deg, got {lat:g}")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"--home: longitude must be in [-180, 180] deg, got {lon:g}")
    if abs(alt) > 1e4:
        raise ValueError(f"--home: altitude must be within +-10000 m, got {alt:g}")
    return lat, lon, alt


def _write(out: Path, text: str, force: bool) -> str | None:
    """Write text to out (atomically); an error message, or None."""
    if out.exists() and not force:
        return f"{out}: exists (--force overwrites it); nothing was written"
    if out.is_dir():
        return f"{out}: is a directory"
    tmp = out.with_name(out.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, out)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        return f"{out}: cannot write ({e.strerror or e})"
    return None


def import_plan_cmd(plan_path: Path, out: Path, home: str | None, name: str | None,
                    force: bool) -> int:
    """`vosc import-plan FILE.plan --out MISSION.yaml [--home LAT,LON,ALT]`."""
    from vosc_mission.mission import describe_mission, dump_mission
    from vosc_mission.qgc import PlanError, plan_to_mission, read_plan

    try:
        origin = parse_home(home)
        plan = read_plan(plan_path)
        mission, notes = plan_to_mission(plan, origin, name)
    except (ValueError, PlanError) as e:
        return _fail(str(e))
    for note in notes:
        print(f"skipped: {note}", file=sys.stderr)
    error = _write(out, dump_mission(mission), force)
    if error is not None:
        return _fail(error)
    lat, lon, alt = mission.home.tolist()
    print(f"{out}: {describe_mission(mission)}; local ENU about home {lat:.7f}, {lon:.7f}, "
          f"{alt:.2f} m")
    return ExitCode.OK


def export_plan_cmd(mission_path: Path, out: Path, home: str | None, force: bool) -> int:
    """`vosc export-plan MISSION.yaml --out FILE.plan [--home LAT,LON,ALT]`."""
    from vosc_mission.mission import MissionError, load_mission
    from vosc_mission.qgc import dump_plan, mission_to_plan

    try:
        origin = parse_home(home)
        mission = load_mission(mission_path)
    except (ValueError, MissionError) as e:
        return _fail(str(e))
    if origin is None and mission.home is None:
        return _fail(f"{mission_path}: home: the mission has no home position: give "
                     "--home LAT,LON,ALT (where its local origin is)")
    plan = mission_to_plan(mission, origin)
    error = _write(out, dump_plan(plan), force)
    if error is not None:
        return _fail(error)
    items = plan["mission"]["items"]
    lat, lon, alt = plan["mission"]["plannedHomePosition"]
    print(f"{out}: {len(mission.route)} positions in {len(items)} items about home "
          f"{lat:.7f}, {lon:.7f}, {alt:.2f} m (obstacles, geofence and vehicle limits are "
          "not part of a plan)")
    return ExitCode.OK
