"""Timing figures of `vosc fly-mission MISSION --log DIR` runs on the built-in mock.

    python -m tests.e2e.timing_figures DIR [DIR ...]

Per run (one JSON line): setpoint rate and interval jitter of the slot grid as the mock's
kernel received it (DIR/vehicle/setpoints.csv `kernel_time`, mission time > 0.05 s, up to
the service's last mission setpoint; each of the service's slot setpoints matched to the
nearest kernel stamp, so the extra track setpoints, trajectory.csv `sent_by` = track, are
left out of the intervals), as the mock's loop handled them (`recv_time`), as the service
sent them (summary.json); the rate of track setpoints and of all setpoints received, the
longest gap between two received setpoints; track-to-setpoint latency and decision time
(summary.json), and the send path (kernel receive minus the service's stamp taken after
`set_velocity_ned`).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def _pct(x: np.ndarray, q: float) -> float:
    return round(float(np.percentile(x, q)), 2) if x.size else float("nan")


def run_figures(log_dir: Path) -> dict:
    """Figures (ms, Hz) of one flight log directory written with the built-in mock."""
    s = json.loads((log_dir / "summary.json").read_text())
    rate = float(s["rate_hz_asked"])
    with (log_dir / "trajectory.csv").open() as fh:
        traj = list(csv.DictReader(fh))
    sent = np.array([float(r["sent_unix"]) for r in traj])
    slot = np.array([r.get("sent_by", "slot") != "track" for r in traj], dtype=bool)
    with (log_dir / "vehicle" / "setpoints.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["t"] not in ("", "nan") and float(r["t"]) > 0.05]
    kernel = np.array([float(r["kernel_time"]) for r in rows])
    handled = np.array([float(r["recv_time"]) for r in rows])
    keep = kernel <= sent[-1] + 0.01  # after the last mission setpoint MAVSDK re-sends at 20 Hz
    kernel, handled = kernel[keep], handled[keep]
    idx = np.clip(np.searchsorted(kernel, sent), 1, kernel.size - 1)
    near = np.where(np.abs(kernel[idx] - sent) < np.abs(kernel[idx - 1] - sent), idx, idx - 1)
    path = (kernel[near] - sent) * 1e3
    grid = np.unique(near[slot & (sent >= kernel[0] - 0.01)])  # the slot sends, as received
    jk = np.abs(np.diff(kernel[grid]) - 1.0 / rate) * 1e3
    jh = np.abs(np.diff(handled[grid]) - 1.0 / rate) * 1e3
    span = kernel[-1] - kernel[0]
    return {
        "dir": str(log_dir), "goal": s["goal_reached"], "mission_s": s["mission_time_s"],
        "setpoints_received": int(kernel.size),
        "rate_received_hz": round((kernel.size - 1) / span, 2),
        "slot_rate_received_hz": round((grid.size - 1) / (kernel[grid[-1]] - kernel[grid[0]]), 2),
        "track_setpoint_rate_hz": round(float(np.sum(~slot)) / span, 2),
        "longest_gap_received_ms": _pct(np.diff(kernel) * 1e3, 100),
        "jitter_p50_kernel_ms": _pct(jk, 50), "jitter_p99_kernel_ms": _pct(jk, 99),
        "jitter_max_kernel_ms": _pct(jk, 100), "jitter_p99_handled_ms": _pct(jh, 99),
        "jitter_p99_sent_ms": s["interval_jitter"].get("p99_ms"),
        "track_to_setpoint_p50_ms": s["track_to_setpoint"].get("p50_ms"),
        "track_to_setpoint_p99_ms": s["track_to_setpoint"].get("p99_ms"),
        "decision_p50_ms": s["decision"].get("p50_ms"), "decision_p99_ms": s["decision"].get("p99_ms"),
        "send_path_p50_ms": _pct(path, 50), "send_path_p99_ms": _pct(path, 99),
        "late_slots": s["late_slots"],
    }


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(json.dumps(run_figures(Path(arg))))
