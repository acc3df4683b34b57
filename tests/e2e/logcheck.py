"""Strict reader for a flight log (docs/robustness.md: "the flight log up to the fault is intact and
readable"): every line of every CSV and JSONL file is parsed, not just the columns a plot
needs. Shared by the fault tests."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

# columns that hold text; every other column must be a number or empty
TEXT_COLUMNS = {"mode", "flight_mode", "sent_by", "id", "event", "detail", "frame"}
SERVICE_CSV = ("trajectory.csv", "obstacles.csv", "tracks.csv")
VEHICLE_CSV = ("trajectory.csv", "obstacles.csv", "setpoints.csv", "events.csv")


def read_csv_strict(path: Path) -> list[dict[str, str]]:
    """All rows of `path`; AssertionError naming file and line on a torn or malformed row."""
    text = path.read_text(encoding="utf-8")
    assert text.endswith("\n"), f"{path}: last line is torn (no newline)"
    rows: list[dict[str, str]] = []
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        assert len(set(header)) == len(header) > 0, f"{path}: bad header {header}"
        for row in reader:
            where = f"{path}:{reader.line_num}"
            assert len(row) == len(header), f"{where}: {len(row)} fields, header has {len(header)}"
            for name, value in zip(header, row, strict=True):
                if name in TEXT_COLUMNS or value == "":
                    continue
                try:
                    float(value)
                except ValueError:
                    raise AssertionError(f"{where}: {name}={value!r} is not a number") from None
            rows.append(dict(zip(header, row, strict=True)))
    return rows


def read_jsonl_strict(path: Path) -> list[dict]:
    text = path.read_text(encoding="utf-8")
    assert text == "" or text.endswith("\n"), f"{path}: last line is torn (no newline)"
    out = []
    for k, line in enumerate(text.splitlines(), 1):
        try:
            rec = json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
        except ValueError as exc:
            raise AssertionError(f"{path}:{k}: not strict JSON ({exc}): {line[:120]!r}") from None
        assert isinstance(rec, dict) and isinstance(rec.get("event"), str), f"{path}:{k}: {line[:120]}"
        out.append(rec)
    return out


def assert_log_readable(log: Path, *, summary: bool | None = None, vehicle: bool = True,
                        min_rows: int = 10) -> dict:
    """Parse the whole flight log in `log` (and the mock's ground truth in log/vehicle).

    summary: True = summary.json must exist (a clean ending), False = must not (SIGKILL),
    None = either. min_rows: trajectory rows at least.
    Returns {"events": [...], "trajectory": rows, "summary": dict | None}.
    """
    files = {name: read_csv_strict(log / name) for name in SERVICE_CSV}
    traj = files["trajectory.csv"]
    assert len(traj) >= min_rows, f"{log}: only {len(traj)} trajectory rows"
    t = [float(r["t"]) for r in traj]
    assert all(b > a for a, b in zip(t, t[1:], strict=False)), f"{log}: mission time not increasing"
    assert all(math.isfinite(x) for x in t)
    events = read_jsonl_strict(log / "events.jsonl")
    assert events and events[0]["event"] == "start", events[:1]
    data = None
    path = log / "summary.json"
    if summary is True:
        assert path.is_file(), f"{log}: no summary.json"
    if summary is False:
        assert not path.exists(), f"{log}: summary.json after a SIGKILL?"
    if path.is_file():
        data = json.loads(path.read_text(), parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
        assert data["setpoints"] == len(traj), (data["setpoints"], len(traj))
    if vehicle and (log / "vehicle").is_dir():
        for name in VEHICLE_CSV:
            if (log / "vehicle" / name).exists():
                read_csv_strict(log / "vehicle" / name)
    return {"events": events, "trajectory": traj, "summary": data}
