#!/usr/bin/env python3
"""CPU, memory and setpoint timing of `vosc fly-mission` flying a mission against the mock.

    python deploy/measure_cpu.py MISSION [--rate HZ] [--interval S] [--out DIR] [--vosc CMD]

Starts the mock vehicle (`python -m vosc_mission.vehicle.mock --mission MISSION`) and the
service (`vosc fly-mission MISSION --connect udpout://127.0.0.1:PORT --tracks ...`) as two
separate processes, samples /proc/PID/stat (utime + stime) and /proc/PID/status (VmRSS,
VmHWM, Threads) of each every --interval seconds until the service exits, and prints one
JSON object: per process wall time, CPU seconds, mean CPU % of one core over the whole
run and over the flight (from the first sample after start-up, --skip seconds, to the
end), the highest window CPU %, RSS at the end and peak RSS (MiB); over the offboard
phase also each service thread's CPU (`main`: the event loop; the others by name and
thread id: MAVSDK's C++ threads, asyncio's executor, the watchdog), and the setpoint
timing of the flight log (DIR/service, the mock's log in DIR/service/vehicle;
tests/e2e/timing_figures.py: slot jitter at the mock's kernel, track setpoints,
track-to-setpoint latency). `--vosc` runs another build of the service against the same
mock, e.g. `env PYTHONPATH=/path/to/other/tree python -P -m vosc_mission.cli` (-P: not
the current directory first). Linux only.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TICKS = os.sysconf("SC_CLK_TCK")  # clock ticks per second in /proc/PID/stat


@dataclass
class Sample:
    t: float  # s, wall clock (time.time(), to match the flight log's "unix" stamps)
    cpu: float  # s, utime + stime of all threads
    rss: float  # MiB
    hwm: float  # MiB, peak RSS so far
    threads: int
    per_thread: dict[str, float] = field(default_factory=dict)  # s of CPU by thread name


@dataclass
class Series:
    name: str
    samples: list[Sample] = field(default_factory=list)

    def phase(self, t0: float, t1: float) -> dict[str, Any]:
        """Mean CPU % (whole process and per thread name) and the RSS range between
        wall-clock times t0 and t1 (s)."""
        s = [x for x in self.samples if t0 <= x.t <= t1]
        if len(s) < 2 or s[-1].t <= s[0].t:
            return {"samples": len(s)}
        wall = s[-1].t - s[0].t
        threads = {
            name: round(100.0 * (s[-1].per_thread.get(name, 0.0) - s[0].per_thread.get(name, 0.0))
                        / wall, 2)
            for name in s[-1].per_thread
        }  # fmt: skip
        return {
            "threads_cpu_pct": dict(sorted(threads.items(), key=lambda kv: -kv[1])),
            "samples": len(s),
            "wall_s": round(s[-1].t - s[0].t, 2),
            "cpu_s": round(s[-1].cpu - s[0].cpu, 3),
            "cpu_pct": round(100.0 * (s[-1].cpu - s[0].cpu) / (s[-1].t - s[0].t), 1),
            "rss_mib_min": round(min(x.rss for x in s), 1),
            "rss_mib_max": round(max(x.rss for x in s), 1),
        }

    def summary(self, skip_s: float) -> dict[str, float | int | None]:
        s = self.samples
        if len(s) < 2:
            return {"samples": len(s)}
        wall = s[-1].t - s[0].t
        flight = [x for x in s if x.t - s[0].t >= skip_s] or s[-2:]
        fwall = flight[-1].t - flight[0].t
        windows = [
            100.0 * (b.cpu - a.cpu) / (b.t - a.t)
            for a, b in zip(s, s[1:], strict=False)
            if b.t > a.t
        ]
        return {
            "samples": len(s),
            "wall_s": round(wall, 2),
            "cpu_s": round(s[-1].cpu - s[0].cpu, 2),
            "cpu_pct_run": round(100.0 * (s[-1].cpu - s[0].cpu) / wall, 1) if wall else None,
            "cpu_pct_flight": (
                round(100.0 * (flight[-1].cpu - flight[0].cpu) / fwall, 1) if fwall else None
            ),
            "cpu_pct_window_median": round(statistics.median(windows), 1) if windows else None,
            "cpu_pct_window_max": round(max(windows), 1) if windows else None,
            "rss_mib_end": round(s[-1].rss, 1),
            "rss_mib_peak": round(max(x.hwm for x in s), 1),
            "threads_max": max(x.threads for x in s),
        }


def read_proc(pid: int) -> Sample | None:
    """One sample of a live process, or None when it has gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        status = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
    utime, stime = int(fields[11]), int(fields[12])  # fields 14 and 15 of stat(5)
    kv = {}
    for line in status.splitlines():
        key, _, value = line.partition(":")
        kv[key] = value.strip()
    if kv.get("State", "").startswith("Z"):
        return None

    def kib(key: str) -> float:
        return float(kv.get(key, "0 kB").split()[0]) / 1024.0

    return Sample(time.time(), (utime + stime) / TICKS, kib("VmRSS"), kib("VmHWM"),
                  int(kv.get("Threads", "0")), _per_thread(pid))  # fmt: skip


def _per_thread(pid: int) -> dict[str, float]:
    """s of CPU (user + system) of each thread of pid: `main` (the event loop), the others
    as NAME/TID (MAVSDK's C++ threads, asyncio's executor, the watchdog)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            stat = (task / "stat").read_text()
        except (FileNotFoundError, ProcessLookupError):
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        key = "main" if task.name == str(pid) else f"{name}/{task.name}"
        out[key] = (int(fields[11]) + int(fields[12])) / TICKS
    return out


def _timing(log_dir: Path) -> dict[str, Any]:
    """The setpoint timing of one flight log with its mock's log in DIR/vehicle."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's tests/
    try:
        from tests.e2e.timing_figures import run_figures
    except ImportError as exc:
        return {"error": f"tests/e2e/timing_figures.py not found: {exc}"}
    try:
        return run_figures(log_dir)
    except (OSError, KeyError, ValueError, IndexError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mission", type=Path)
    p.add_argument("--rate", type=float, default=50.0, help="fly-mission loop rate, Hz")
    p.add_argument("--interval", type=float, default=0.5, help="sampling period, s")
    p.add_argument("--skip", type=float, default=5.0, help="start-up seconds left out of 'flight'")
    p.add_argument("--out", type=Path, help="log directory (default: a temporary one)")
    p.add_argument("--vosc", default=f"{shlex.quote(sys.executable)} -m vosc_mission.cli",
                   help="command that runs vosc (e.g. /opt/vosc/venv/bin/vosc)")  # fmt: skip
    ns = p.parse_args(argv)
    out = ns.out or Path(tempfile.mkdtemp(prefix="vosc-cpu-"))
    out.mkdir(parents=True, exist_ok=True)
    tracks = free_udp_port()
    mock = subprocess.Popen(
        [sys.executable, "-m", "vosc_mission.vehicle.mock", "--mission", str(ns.mission),
         "--tracks-to", f"127.0.0.1:{tracks}", "--log", str(out / "service" / "vehicle")],
        stdout=subprocess.PIPE, stderr=open(out / "mock.stderr", "w"), text=True,
    )  # fmt: skip
    service = None
    try:
        assert mock.stdout is not None
        ready = json.loads(mock.stdout.readline())
        cmd = [*shlex.split(ns.vosc), "fly-mission", str(ns.mission),
               "--connect", f"udpout://127.0.0.1:{ready['mavlink_port']}",
               "--tracks", f"udp://127.0.0.1:{tracks}", "--log", str(out / "service"),
               "--rate", f"{ns.rate:g}"]  # fmt: skip
        service = subprocess.Popen(
            cmd, stdout=open(out / "service.stdout", "w"), stderr=open(out / "service.stderr", "w")
        )
        series = {"service": Series("service"), "mock": Series("mock")}
        pids = {"service": service.pid, "mock": mock.pid}
        while service.poll() is None:
            for name, pid in pids.items():
                sample = read_proc(pid)
                if sample is not None:
                    series[name].samples.append(sample)
            time.sleep(ns.interval)
        result = {
            "command": shlex.join(cmd),
            "mission": str(ns.mission),
            "rate_hz": ns.rate,
            "exit_code": service.returncode,
            "log_dir": str(out),
            "cpu": (
                Path("/proc/cpuinfo")
                .read_text()
                .split("model name")[1]
                .split("\n")[0]
                .strip(": \t")
            ),  # fmt: skip
            "load_avg_1min": os.getloadavg()[0],
        }
        result |= {name: s.summary(ns.skip) for name, s in series.items()}
        # The offboard phase (planning loop flying the route), from the service's log.
        marks = {}
        events = out / "service" / "events.jsonl"
        for line in events.read_text().splitlines() if events.exists() else []:
            ev = json.loads(line)
            if ev.get("event") in ("offboard_started", "end_of_mission"):
                marks.setdefault(ev["event"], ev["unix"])
        if len(marks) == 2:
            t0, t1 = marks["offboard_started"], marks["end_of_mission"]
            result["offboard_phase"] = {
                "mission_time_s": round(t1 - t0, 2),
                **{name: s.phase(t0, t1) for name, s in series.items()},
            }
        result["timing"] = _timing(out / "service")
        print(json.dumps(result, indent=2))
        return 0 if service.returncode == 0 else 3
    finally:
        for proc in (service, mock):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    proc.kill()


if __name__ == "__main__":
    sys.exit(main())
