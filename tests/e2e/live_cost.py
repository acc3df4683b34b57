"""What `--live` costs a flight on the built-in mock: CPU of the `vosc fly-mission` process
and the setpoint timing, with the live view off and on (a client subscribed to every
channel, tests/e2e/live_client.py), runs interleaved.

    python -m tests.e2e.live_cost OUT [--mission M] [--runs N]
    python -m tests.e2e.live_cost OUT --per-cycle     # the scene's cost per loop pass

One JSON line per run: live, exit code, CPU s and mean % of one core over the whole process
and over the offboard phase (/proc/PID/stat, sampled every 0.2 s; the phase from the
flight log's offboard_started .. end_of_mission), the messages the client received, and
the timing figures of tests/e2e/timing_figures.py (setpoint interval jitter as sent and as
the mock's kernel received them). --per-cycle: SceneRecorder.on_cycle into a flight.mcap
in-process, 50 Hz of mission time for 60 s, against 1, 8 and 64 obstacles, without and
with a live view serving (no client): p50 / p99 / max of all passes (wall clock), and of
the 10 Hz scene passes the wall-clock median and the CPU time (thread) median and p90, ms
(on a loaded machine the wall clock holds the waits for a core too).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from tests.e2e.live_client import free_tcp_port
from tests.e2e.timing_figures import run_figures

ROOT = Path(__file__).resolve().parents[2]
TICKS = __import__("os").sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime + stime


def one_run(mission: Path, log_dir: Path, live: bool) -> dict:
    cmd = [sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(mission), "--log",
           str(log_dir), "--quiet"]
    port = free_tcp_port()
    if live:
        cmd += ["--live", "--live-port", str(port)]
    service = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    client = (subprocess.Popen([sys.executable, "-m", "tests.e2e.live_client", str(port)],
                               stdout=subprocess.PIPE, text=True, cwd=ROOT) if live else None)
    samples: list[tuple[float, float]] = []
    while service.poll() is None:
        c = _cpu_s(service.pid)
        if c is not None:
            samples.append((time.time(), c))
        time.sleep(0.2)
    received = json.loads(client.communicate(timeout=30)[0] or "{}") if client else {}
    marks: dict[str, float] = {}
    for line in (log_dir / "events.jsonl").read_text().splitlines():
        ev = json.loads(line)
        if ev["event"] in ("offboard_started", "end_of_mission"):
            marks.setdefault(ev["event"], ev["unix"])
    t0, t1 = marks.get("offboard_started", 0.0), marks.get("end_of_mission", 0.0)
    phase = [c for t, c in samples if t0 <= t <= t1]
    wall = samples[-1][0] - samples[0][0] if len(samples) > 1 else float("nan")
    out = {"live": live, "exit": service.returncode, "log": str(log_dir),
           "cpu_s": samples[-1][1] if samples else None,
           "cpu_pct": round(100 * samples[-1][1] / wall, 1) if samples else None}
    if len(phase) > 1:
        out["offboard_s"] = round(t1 - t0, 2)
        out["offboard_cpu_pct"] = round(100 * (phase[-1] - phase[0]) / (t1 - t0), 1)
    out["received"] = sum(received.values())
    out["received_scene"] = received.get("/scene", 0)
    out["timing"] = run_figures(log_dir)
    return out


def per_cycle(out: Path, n_obstacles: int, live: bool) -> dict:
    import numpy as np

    from vosc_mission.core.types import Obstacles
    from vosc_mission.mcaplog import McapLog
    from vosc_mission.mission import load_mission
    from vosc_mission.planners import make_planner
    from vosc_mission.viz import live as live_view
    from vosc_mission.viz.recorder import SceneRecorder

    mission = load_mission(ROOT / "missions" / "paper_single_dynamic.yaml")
    planner = make_planner("vosc", mission)
    if live:
        from vosc_mission.mcaplog import CHANNELS

        live_view.serve(CHANNELS, 0)
    try:
        log = McapLog(out / f"cycle-{n_obstacles}-{int(live)}.mcap", "wb")
        rec = SceneRecorder(mission.vehicle, mission.planner,
                            lambda topic, ts, msg: log.write(topic, ts, msg))
        rng = np.random.default_rng(1)
        ids = tuple(f"o{i}" for i in range(n_obstacles))
        cost, ticks = [], []
        for k in range(3000):
            t = 0.02 * k
            p = np.array([t, t, t])
            obs = Obstacles(ids, p + rng.uniform(-10, 10, (n_obstacles, 3)),
                            rng.uniform(-1, 1, (n_obstacles, 3)), np.full(n_obstacles, 1.0),
                            np.broadcast_to(np.eye(3) * 0.01, (n_obstacles, 3, 3)).copy())
            before = rec.scenes
            c0, u0 = time.perf_counter(), time.thread_time()
            rec.on_cycle(1e9 + t, t, p, np.ones(3), np.ones(3), obs, planner, "track")
            dt, du = time.perf_counter() - c0, time.thread_time() - u0
            cost.append(dt)
            if rec.scenes > before and k > 0:  # the first pass compiles the cone kernel
                ticks.append((dt, du))
        log.close()
    finally:
        live_view.stop()
    ms = np.array(cost[1:]) * 1e3
    wall, cpu = (np.array(x) * 1e3 for x in zip(*ticks, strict=True))
    return {"obstacles": n_obstacles, "live": live, "p50_ms": round(float(np.median(ms)), 4),
            "p99_ms": round(float(np.percentile(ms, 99)), 3), "max_ms": round(float(ms.max()), 3),
            "scene_pass_p50_ms": round(float(np.median(wall)), 3),
            "scene_pass_cpu_p50_ms": round(float(np.median(cpu)), 3),
            "scene_pass_cpu_p90_ms": round(float(np.percentile(cpu, 90)), 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--mission", type=Path, default=ROOT / "tests" / "data" / "fly_e2e.yaml")
    p.add_argument("--runs", type=int, default=2, help="runs with and without --live each")
    p.add_argument("--per-cycle", action="store_true", help="the scene's cost per loop pass")
    ns = p.parse_args(argv)
    ns.out.mkdir(parents=True, exist_ok=True)
    if ns.per_cycle:
        for live in (False, True):
            for n in (1, 8, 64):
                print(json.dumps(per_cycle(ns.out, n, live)), flush=True)
        return 0
    for k in range(ns.runs):
        for live in (False, True):
            res = one_run(ns.mission, ns.out / f"{'on' if live else 'off'}-{k}", live)
            print(json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
