"""Fly missions on the built-in mock and on PX4 SITL, side by side, and print the table.

    python -m tests.px4.table --out DIR [--instance N] [MISSION ...]

Default missions: the paper's experiments 1 and 2 and every case in missions/cases/. The
mock is judged from its own ground truth, PX4 SITL from PX4's local position on the GCS
link (virtual obstacles live in that frame), with SIH's truth beside it. Writes
DIR/table.md and DIR/results.json; prints the table. Real time: ~1 min per mission per
vehicle.
"""

from __future__ import annotations

import argparse
import csv
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.px4.judge import judge_sitl
from tests.px4.sitl import GCS_PORT, TRUTH_BASE_PORT, EstimateRecorder, TruthRecorder, start_sitl
from vosc_mission.mission import load_mission
from vosc_mission.sim.metrics import judge_run, read_trajectory

ROOT = Path(__file__).resolve().parents[2]
VOSC = [sys.executable, "-m", "vosc_mission.cli", "fly-mission"]


def default_missions() -> list[Path]:
    m = ROOT / "missions"
    return [m / "paper_single_dynamic.yaml", m / "paper_multi_dynamic.yaml",
            m / "paper_random_indoor.yaml", *sorted((m / "cases").glob("*.yaml"))]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _goal_t(log: Path) -> float | None:
    for line in (log / "events.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if rec["event"] == "goal_reached":
            return float(rec["t"])
    return None


def _commands(log: Path) -> np.ndarray:
    with (log / "trajectory.csv").open() as fh:
        return np.array([(float(r["t"]), float(r["cmd_vx"]), float(r["cmd_vy"]), float(r["cmd_vz"]))
                         for r in csv.DictReader(fh) if r["t"]]).reshape(-1, 4)


def fly_mock(mission: Path, work: Path) -> dict:
    log = work / "mock"
    proc = subprocess.run([*VOSC, str(mission), "--log", str(log), "--on-exit", "hold"],
                          capture_output=True, text=True, timeout=600)
    (work / "mock.out").write_text(proc.stdout + proc.stderr)  # what the command said
    return judge_mock(log, mission, proc.returncode)


def judge_mock(log: Path, mission: Path, code: int) -> dict:
    """The mock flight in `log` judged from the mock's ground truth."""
    m = load_mission(mission)
    truth = read_trajectory(log / "vehicle" / "trajectory.csv")
    v = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv", m)
    t_goal = _goal_t(log)
    t_end = t_goal if t_goal is not None else float(truth.t[-1])
    inside = (truth.t >= 0.0) & (truth.t <= t_end)
    speed = np.linalg.norm(truth.velocity[inside], axis=1)
    cmd = _commands(log)
    tt = truth.t[inside & (truth.t >= cmd[0, 0]) & (truth.t <= cmd[-1, 0])]
    c = np.stack([np.interp(tt, cmd[:, 0], cmd[:, k]) for k in (1, 2, 3)], axis=1)
    sel = inside & (truth.t >= cmd[0, 0]) & (truth.t <= cmd[-1, 0])
    err = np.linalg.norm(c - truth.velocity[sel], axis=1)
    return {"exit": code, "goal": t_goal is not None, "contact": v.contact,
            "min_clearance_m": v.min_clearance_m, "flight_time_s": t_end,
            "speed_ratio": float(speed.max()) / m.vehicle.max_speed,
            "velocity_error_p99_mps": float(np.percentile(err, 99)) if err.size else None}


def fly_sitl(mission: Path, work: Path, instance: int) -> dict:
    truth = TruthRecorder(TRUTH_BASE_PORT + instance)
    estimate = EstimateRecorder(GCS_PORT, sysid=instance + 1)
    sitl = start_sitl(work / "px4", instance)
    try:
        truth.wait_for_samples(5, 15.0)
        log = work / "sitl"
        proc = subprocess.run(
            [*VOSC, str(mission), "--connect", sitl.mavsdk_url, "--virtual-obstacles",
             "--tracks", f"udp://127.0.0.1:{_free_port()}", "--log", str(log),
             "--on-exit", "hold", "--ready-timeout", "60"],
            capture_output=True, text=True, timeout=600)
        (work / "sitl.out").write_text(proc.stdout + proc.stderr)
        v = judge_sitl(estimate.rows(), truth.rows(), log, load_mission(mission))
    finally:
        sitl.stop()
        truth.close()
        estimate.close()
    out = v.as_dict()
    out["exit"] = proc.returncode
    return out


def _f(x, fmt: str) -> str:
    return "n/a" if x is None else format(x, fmt)


def table(rows: list[dict]) -> str:
    head = ("| mission | vehicle | outcome | min clearance m | flight time s | max speed / max_speed "
            "| velocity error p99 m/s |\n|---|---|---|---:|---:|---:|---:|\n")
    lines = []
    for r in rows:
        for name, d in (("mock", r["mock"]), ("PX4 SITL", r["sitl"])):
            ok = d["exit"] == 0 and d.get("goal", d.get("goal_reached")) and not d["contact"]
            outcome = ("ok" if ok else ("CONTACT" if d["contact"] else f"exit {d['exit']}"))
            clear = _f(d["min_clearance_m"], ".2f")
            if name == "PX4 SITL" and d.get("true_min_clearance_m") is not None:
                clear += f" (truth {d['true_min_clearance_m']:.2f})"
            lines.append(f"| {r['mission']} | {name} | {outcome} | {clear} | "
                         f"{_f(d['flight_time_s'], '.1f')} | {_f(d['speed_ratio'], '.2f')} | "
                         f"{_f(d['velocity_error_p99_mps'], '.2f')} |")
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.px4.table")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--instance", type=int, default=1)
    ap.add_argument("--no-mock", action="store_true")
    ap.add_argument("--rejudge", action="store_true",
                    help="judge the flights already in --out again, fly nothing")
    ap.add_argument("missions", nargs="*", type=Path)
    args = ap.parse_args(argv)
    if args.rejudge:
        rows = json.loads((args.out / "results.json").read_text())
        for row in rows:
            mission = next(p for p in default_missions() if p.stem == row["mission"])
            row["mock"] = judge_mock(args.out / row["mission"] / "mock", mission,
                                     row["mock"]["exit"])
        (args.out / "results.json").write_text(json.dumps(rows, indent=2, default=float))
        text = table(rows)
        (args.out / "table.md").write_text(text)
        print(text)
        return 0
    rows = []
    for mission in args.missions or default_missions():
        work = args.out / mission.stem
        work.mkdir(parents=True, exist_ok=True)
        row = {"mission": mission.stem,
               "mock": None if args.no_mock else fly_mock(mission, work),
               "sitl": fly_sitl(mission, work, args.instance)}
        rows.append(row)
        (args.out / "results.json").write_text(json.dumps(rows, indent=2, default=float))
        print(json.dumps(row, default=float), flush=True)
    if not args.no_mock:
        text = table(rows)
        (args.out / "table.md").write_text(text)
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
