"""Fly one mission on PX4 SITL several times in a row and count the outcomes.

    python -m tests.px4.repeat --out DIR [--instance 9] [--runs 10] [MISSION]

Default mission: missions/cases/head_on.yaml with --virtual-obstacles. Each run starts a
fresh PX4 SITL instance (fresh parameters), connects the service through a `Relay` (no
cut: it only watches PX4's modes) and records: exit code, the `offboard_started` event's
`confirmed_after_s` (s from the acknowledged offboard start to PX4 reporting OFFBOARD),
any `takeover` event, goal reached, and the minimum clearance from PX4's local position
and from SIH's truth. Never binds the shared GCS port 14550. Writes DIR/runs.json and
prints one JSON line per run, then a summary line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tests.px4.faults import Relay, clearance, events, start_service
from tests.px4.sitl import TRUTH_BASE_PORT, TruthRecorder, start_sitl
from vosc_mission.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
HEAD_ON = ROOT / "missions" / "cases" / "head_on.yaml"


def fly_once(mission_path: Path, work: Path, instance: int) -> dict:
    """One flight on a fresh SITL instance; a dict of what happened."""
    mission = load_mission(mission_path)
    truth = TruthRecorder(TRUTH_BASE_PORT + instance)
    relay = Relay(instance)
    log = work / "log"
    proc = None
    try:
        sitl = start_sitl(work / "px4", instance)
    except Exception:
        truth.close()
        relay.close()
        raise
    try:
        truth.wait_for_samples(5, 15.0)
        proc = start_service(mission_path, relay.url, log, "--on-exit", "hold")
        code = proc.wait(timeout=400)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        sitl.stop()
        truth.close()
        relay.close()
    ev = events(log)
    by = {}
    for e in ev:
        by.setdefault(e["event"], e)
    out: dict = {"exit": code, "goal": "goal_reached" in by,
                 "takeover": [e for e in ev if e["event"] == "takeover"]}
    start = by.get("offboard_started")
    out["confirmed_after_s"] = None if start is None else start.get("confirmed_after_s")
    if start is not None:
        t0 = float(start["unix"])
        end = by.get("goal_reached") or by.get("end_of_mission")
        t_end = float(end["unix"]) if end else t0 + 60.0
        est = relay.positions()
        est = est[(est[:, 0] >= t0) & (est[:, 0] <= t_end)]
        c, oid, t = clearance(est, t0, mission)
        out["min_clearance_m"] = round(c, 3)
        out["closest_t_s"] = t
        rows = truth.rows()
        ready = by.get("ready")
        if ready is not None and len(rows):
            k = int(np.argmin(np.abs(rows[:, 0] - float(ready["unix"]))))
            rows = rows.copy()
            rows[:, 1:4] += np.asarray(ready["position_enu"], float) - rows[k, 1:4]
            rows = rows[(rows[:, 0] >= t0) & (rows[:, 0] <= t_end)]
            out["true_min_clearance_m"] = round(clearance(rows, t0, mission)[0], 3)
    out["modes"] = [m for _, m in relay.modes_after(float(start["unix"]))] if start else []
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.px4.repeat")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--instance", type=int, default=9)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("mission", nargs="?", type=Path, default=HEAD_ON)
    args = ap.parse_args(argv)
    runs = []
    for i in range(args.runs):
        r = fly_once(args.mission, args.out / f"run-{i:02d}", args.instance)
        runs.append(r)
        (args.out / "runs.json").write_text(json.dumps(runs, indent=2))
        print(json.dumps(r), flush=True)
    delays = [r["confirmed_after_s"] for r in runs if r["confirmed_after_s"] is not None]
    summary = {"runs": len(runs), "goal_exit0": sum(r["exit"] == 0 and r["goal"] for r in runs),
               "takeovers": sum(len(r["takeover"]) for r in runs),
               "confirmed_after_s": [min(delays), float(np.median(delays)), max(delays)] if delays else None,
               "min_clearance_m": min(r.get("min_clearance_m", np.inf) for r in runs)}
    print(json.dumps(summary), flush=True)
    return 0 if summary["goal_exit0"] == len(runs) and not summary["takeovers"] else 1


if __name__ == "__main__":
    sys.exit(main())
