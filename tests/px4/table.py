"""Fly missions on the built-in mock and on PX4 SITL, side by side, and print the table.

    python -m tests.px4.table --out DIR [--instance N] [--runs K] [MISSION ...]
    python -m tests.px4.table --out DIR --summary RUN_DIR [RUN_DIR ...]

Default missions: the paper's experiments 1 and 2 and every case in missions/cases/. The
mock is judged from its own ground truth, PX4 SITL from PX4's local position on the GCS
link (virtual obstacles live in that frame), with SIH's truth beside it. Writes
DIR/table.md and DIR/results.json; prints the table. Real time: ~1 min per mission per
vehicle. One flight does not settle a clearance (single SITL flights of one mission vary
2x): --runs K flies each mission K times, and --summary judges every mission over all
the flights of one or more such runs (DIR/summary.md: medians, worst flight, targets).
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
            outcome = ("ok" if _ok(d) else ("CONTACT" if d["contact"] else f"exit {d['exit']}"))
            clear = _f(d["min_clearance_m"], ".2f")
            if name == "PX4 SITL" and d.get("true_min_clearance_m") is not None:
                clear += f" (truth {d['true_min_clearance_m']:.2f})"
            lines.append(f"| {r['mission']} | {name} | {outcome} | {clear} | "
                         f"{_f(d['flight_time_s'], '.1f')} | {_f(d['speed_ratio'], '.2f')} | "
                         f"{_f(d['velocity_error_p99_mps'], '.2f')} |")
    return head + "\n".join(lines) + "\n"


def _ok(d: dict) -> bool:
    return bool(d["exit"] == 0 and d.get("goal", d.get("goal_reached")) and not d["contact"])


def summary(rows: list[dict], speed_tolerance: float = 1.05, ratio_target: float = 0.7) -> str:
    """Every mission over all its flights (rows of one or more table runs): flights ok on
    each vehicle, SITL's worst and median clearance against the mock's median, the
    highest speed over max_speed, and whether PX4 SITL met the targets (every flight ok,
    speed within `speed_tolerance` x max_speed, median clearance at least `ratio_target`
    of the mock's)."""
    head = ("| mission | flights mock / SITL | ok mock / SITL | mock median clearance m | "
            "SITL median (worst; SIH truth's worst) clearance m | SITL / mock (medians) | SITL max speed / "
            "max_speed | SITL targets |\n|---|---:|---:|---:|---:|---:|---:|---|\n")
    lines = []
    for name in dict.fromkeys(r["mission"] for r in rows):
        mock = [r["mock"] for r in rows if r["mission"] == name and r.get("mock")]
        sitl = [r["sitl"] for r in rows if r["mission"] == name and r.get("sitl")]
        mc = [d["min_clearance_m"] for d in mock if d["min_clearance_m"] is not None]
        sc = [d["min_clearance_m"] for d in sitl if d["min_clearance_m"] is not None]
        speeds = [d["speed_ratio"] for d in sitl if d["speed_ratio"] is not None]
        tc = [d["true_min_clearance_m"] for d in sitl if d.get("true_min_clearance_m") is not None]
        m_med = float(np.median(mc)) if mc else None
        s_med = float(np.median(sc)) if sc else None
        ratio = s_med / m_med if m_med and s_med is not None else None
        misses = []
        if not sitl or not all(_ok(d) for d in sitl):
            misses.append("not every flight ok")
        if speeds and max(speeds) > speed_tolerance:
            misses.append(f"speed {max(speeds):.2f}")
        if ratio is None or ratio < ratio_target:
            misses.append(f"clearance {_f(ratio, '.0%')}")
        lines.append(
            f"| {name} | {len(mock)} / {len(sitl)} | {sum(map(_ok, mock))} / {sum(map(_ok, sitl))}"
            f" | {_f(m_med, '.2f')} | {_f(s_med, '.2f')} ({_f(min(sc) if sc else None, '.2f')}; "
            f"{_f(min(tc) if tc else None, '.2f')})"
            f" | {_f(ratio, '.0%')} | {_f(max(speeds) if speeds else None, '.2f')} | "
            f"{'met' if not misses else 'not met: ' + ', '.join(misses)} |")
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.px4.table")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--instance", type=int, default=1)
    ap.add_argument("--no-mock", action="store_true")
    ap.add_argument("--rejudge", action="store_true",
                    help="judge the flights already in --out again, fly nothing")
    ap.add_argument("--runs", type=int, default=1, help="flights per mission per vehicle")
    ap.add_argument("--summary", nargs="+", type=Path, metavar="DIR",
                    help="fly nothing: every mission over the flights of these table runs")
    ap.add_argument("missions", nargs="*", type=Path)
    args = ap.parse_args(argv)
    if args.summary:
        rows = [r for d in args.summary for r in json.loads((d / "results.json").read_text())]
        text = summary(rows)
        (args.out / "summary.md").write_text(text)
        print(text)
        return 0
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
    for run in range(args.runs):
        for mission in args.missions or default_missions():
            work = args.out / (mission.stem if args.runs == 1 else f"{mission.stem}-{run}")
            work.mkdir(parents=True, exist_ok=True)
            row = {"mission": mission.stem,
                   "mock": None if args.no_mock else fly_mock(mission, work),
                   "sitl": fly_sitl(mission, work, args.instance)}
            rows.append(row)
            (args.out / "results.json").write_text(json.dumps(rows, indent=2, default=float))
            print(json.dumps(row, default=float), flush=True)
    if not args.no_mock:
        text = table(rows) + ("\n" + summary(rows) if args.runs > 1 else "")
        (args.out / "table.md").write_text(text)
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
