"""`vosc fly-mission` against the mock vehicle through the real MAVSDK (each test its own ports).

Figures (setpoint rate and interval jitter the mock received, track-to-setpoint latency from
the service's log) are printed and written to LOG/e2e_figures.json; they are measured, not
asserted (the machine is shared).
"""

from __future__ import annotations

import csv
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.logcheck import assert_log_readable
from tests.e2e.mockjudge import MOCK_GOAL_SLACK
from vosc_mission.mission import load_mission
from vosc_mission.sim.metrics import judge_run, read_obstacles, read_trajectory

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "tests" / "data" / "fly_e2e.yaml"
VOSC = [sys.executable, "-m", "vosc_mission.cli"]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def mock_vehicle(log_dir: Path, tracks_port: int, *args: str, mission: Path = MISSION) -> Iterator[dict]:
    """The mock on free loopback ports with the mission's world; yields its ready line.
    Ideal plant: these tests judge the service's rules, not PX4's loop (tests/px4 does)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "vosc_mission.vehicle.mock", "--mission", str(mission),
         "--tracks-to", f"127.0.0.1:{tracks_port}", "--log", str(log_dir), "--plant", "ideal",
         *args],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line, f"mock exited with {proc.wait(5)} before its ready line"
        ready = json.loads(line)
        assert ready["event"] == "ready"
        yield ready
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def fly_args(ready: dict, tracks_port: int, log_dir: Path, *extra: str, mission: Path = MISSION) -> list[str]:
    return [*VOSC, "fly-mission", str(mission), "--connect", f"udpout://127.0.0.1:{ready['mavlink_port']}",
            "--tracks", f"udp://127.0.0.1:{tracks_port}", "--log", str(log_dir), *extra]


def run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


def mock_states(vehicle_dir: Path) -> list[str]:
    """The mock's state lines ("armed=.. mode=.. landed=..") in order."""
    with (vehicle_dir / "events.csv").open() as fh:
        return [row["detail"] for row in csv.DictReader(fh) if row["event"] == "state"]


def setpoint_figures(vehicle_dir: Path, rate_hz: float) -> dict:
    """Rate and interval jitter of the setpoints the mock received in mission time (kernel
    receive stamps, so the mock's own scheduling delay is not counted)."""
    with (vehicle_dir / "setpoints.csv").open() as fh:
        rows = [(float(r["kernel_time"]), float(r["t"])) for r in csv.DictReader(fh) if r["t"] not in ("", "nan")]
    recv = np.array([r for r, t in rows if t > 0.05])
    iv = np.diff(recv)
    jitter = np.abs(iv - 1.0 / rate_hz) * 1e3
    return {
        "setpoints": int(recv.size),
        "rate_hz": float((recv.size - 1) / (recv[-1] - recv[0])),
        "jitter_p50_ms": float(np.percentile(jitter, 50)),
        "jitter_p99_ms": float(np.percentile(jitter, 99)),
        "jitter_max_ms": float(jitter.max()),
    }


def test_flies_the_mission_avoids_the_obstacle_and_lands(tmp_path: Path) -> None:
    """The README's first command: no --connect, so the service starts the built-in mock."""
    log = tmp_path / "log"
    proc = run([*VOSC, "fly-mission", str(MISSION), "--log", str(log), "--on-exit", "land"])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "goal reached" in proc.stdout
    assert "ground truth" in proc.stdout and "no contact" in proc.stdout, proc.stdout
    mission = load_mission(MISSION)
    verdict = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv", mission,
                        goal_slack=MOCK_GOAL_SLACK)
    assert verdict.reached_goal and not verdict.contact, verdict
    states = mock_states(log / "vehicle")
    assert "mode=OFFBOARD" in " ".join(states)
    assert states[-1].startswith("armed=False") and "landed=ON_GROUND" in states[-1], states[-3:]
    summary = json.loads((log / "summary.json").read_text())
    assert summary["goal_reached"] is True and summary["exit_code"] == 0
    assert summary["tracks"]["tracks_ok"] > 0
    # the mock's range sensor measures the truth's height; its estimate wanders from it
    lo, hi = summary["range_offset_m"]
    assert -1.0 < lo <= hi < 1.0 and hi - lo > 0.0, summary["range_offset_m"]
    # The service's own log is readable by the plotting/judging code.
    own = read_trajectory(log / "trajectory.csv")
    assert own.t.size == summary["setpoints"]
    read_obstacles(log / "obstacles.csv")
    events = [json.loads(line)["event"] for line in (log / "events.jsonl").read_text().splitlines()]
    for name in ("connected", "armed", "takeoff", "offboard_started", "goal_reached", "landing", "landed"):
        assert name in events, name
    figures = {"mission": mission.name, **setpoint_figures(log / "vehicle", 50.0),
               "service_jitter": summary["interval_jitter"],
               "track_to_setpoint": summary["track_to_setpoint"],
               "decision": summary["decision"], "min_clearance_m": verdict.min_clearance_m}
    (log / "e2e_figures.json").write_text(json.dumps(figures, indent=2))
    print("\nfly-mission e2e figures:", json.dumps(figures))


def test_arm_refused_exits_6_and_leaves_the_vehicle_disarmed(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, "--refuse-arm") as ready:
        proc = run(fly_args(ready, tp, log), timeout=60)
    assert proc.returncode == 6, proc.stdout + proc.stderr
    assert "arm" in proc.stderr and "Traceback" not in proc.stderr
    assert all(s.startswith("armed=False") for s in mock_states(log / "vehicle"))
    assert json.loads((log / "summary.json").read_text())["outcome"] == "arm_denied"


def test_offboard_refused_exits_8_and_holds(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, "--refuse-offboard") as ready:
        proc = run(fly_args(ready, tp, log, "--on-exit", "hold"), timeout=90)
    assert proc.returncode == 8, proc.stdout + proc.stderr
    assert "offboard" in proc.stderr.lower() and "Traceback" not in proc.stderr
    states = mock_states(log / "vehicle")
    assert "mode=OFFBOARD" not in " ".join(states)
    assert "mode=HOLD" in states[-1] and "landed=IN_AIR" in states[-1], states[-3:]
    got = assert_log_readable(log, summary=True, min_rows=0)
    assert got["summary"]["exit_code"] == 8


def test_connect_timeout_exits_4(tmp_path: Path) -> None:
    port = free_udp_port()  # nobody there
    proc = run([*VOSC, "fly-mission", str(MISSION), "--connect", f"udpout://127.0.0.1:{port}",
                "--connect-timeout", "1", "--tracks", f"udp://127.0.0.1:{free_udp_port()}",
                "--log", str(tmp_path / "log")], timeout=60)
    assert proc.returncode == 4, proc.stdout + proc.stderr
    assert "no autopilot" in proc.stderr and "Traceback" not in proc.stderr


def test_no_position_exits_5(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, "--health-delay", "600") as ready:
        proc = run(fly_args(ready, tp, log, "--ready-timeout", "2"), timeout=60)
    assert proc.returncode == 5, proc.stdout + proc.stderr
    assert "not ready" in proc.stderr
    assert all(s.startswith("armed=False") for s in mock_states(log / "vehicle"))


def test_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    proc = run([*VOSC, "fly-mission", str(bad), "--log", str(tmp_path / "log")], timeout=60)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    from vosc_mission.commands.fly import fly_cmd

    cases = [
        dict(connect="bogus://x"), dict(tracks="tcp://1.2.3.4"), dict(rate=0.0),
        dict(on_exit="crash"), dict(planner="nope"), dict(tracks="udp://127.0.0.1:99999"),
    ]
    for k, case in enumerate(cases):
        args = dict(mission=MISSION, connect="udpout://127.0.0.1:9", tracks=None,
                    log_dir=tmp_path / f"l{k}", rate=50.0, on_exit="hold", planner="vosc",
                    connect_timeout=1.0, timeout=None)
        args.update(case)
        assert fly_cmd(**args) == 2, case
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (case, err)


def _wait_rows(path: Path, rows: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file() and path.read_text().count("\n") > rows:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} did not reach {rows} rows within {timeout} s")


def test_sigterm_mid_flight_holds_and_keeps_the_log(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp) as ready:
        proc = subprocess.Popen(fly_args(ready, tp, log, "--on-exit", "hold"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_rows(log / "trajectory.csv", 50, timeout=60)  # 1 s into the mission
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        time.sleep(0.3)
    assert proc.returncode == 10, out + err
    states = mock_states(log / "vehicle")
    assert "mode=HOLD" in states[-1] and "landed=IN_AIR" in states[-1], states[-3:]
    events = [json.loads(line) for line in (log / "events.jsonl").read_text().splitlines()]
    names = [e["event"] for e in events]
    assert "signal" in names and "offboard_stopped" in names and "holding" in names
    traj = read_trajectory(log / "trajectory.csv")
    assert traj.t.size >= 50 and np.all(np.diff(traj.t) > 0)
    assert json.loads((log / "summary.json").read_text())["outcome"] == "interrupted"
    assert_log_readable(log, summary=True, min_rows=50)  # every line of every file parses


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def _flood(port: int, stop: threading.Event, counter: list[int]) -> None:
    junk = [
        b"{not json", b"\xff\xfe", b"[]", b'{"v": 2}',
        b'{"v":1,"frame":"local_enu","stamp":NaN,"tracks":[]}',
        b'{"v":1,"frame":"mars","stamp":1,"tracks":[]}',
        json.dumps({"v": 1, "frame": "local_enu", "stamp": time.time(),
                    "tracks": [{"id": "x", "position": [1e9, 0, 0], "radius": 1}]}).encode(),
        b"x" * 65_200,  # above the 65 000-byte limit
    ]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        k = j = 0
        now = time.time()
        while not stop.is_set():
            if k % 4 == 3:  # valid, far outside the sensing range, churning ids
                if k % 1024 == 3:
                    now = time.time()
                data = (b'{"v":1,"frame":"local_enu","stamp":%.3f,"tracks":[{"id":"churn%d",'
                        b'"position":[900,900,50],"radius":1}]}' % (now, k))
            else:
                data = junk[j % len(junk)]
                j += 1
            try:
                s.sendto(data, ("127.0.0.1", port))
            except OSError:
                pass
            k += 1
            if k % 200 == 0:
                time.sleep(0.001)
        counter.append(k)


@pytest.mark.slow  # ~20 s: run with -m slow
def test_malformed_track_flood_during_flight_still_flies(tmp_path: Path) -> None:
    log = tmp_path / "log"
    tp = free_udp_port()
    stop = threading.Event()
    sent: list[int] = []
    with mock_vehicle(log / "vehicle", tp) as ready:
        proc = subprocess.Popen(fly_args(ready, tp, log, "--on-exit", "hold"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_rows(log / "trajectory.csv", 10, timeout=60)
            flooder = threading.Thread(target=_flood, args=(tp, stop, sent), daemon=True)
            t0 = time.monotonic()
            flooder.start()
            rss = [_rss_kib(proc.pid)]
            for _ in range(6):
                time.sleep(0.5)
                rss.append(_rss_kib(proc.pid))
            stop.set()
            flooder.join(5)
            flood_s = time.monotonic() - t0
            out, err = proc.communicate(timeout=90)
        finally:
            stop.set()
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, out + err
    summary = json.loads((log / "summary.json").read_text())
    tracks = summary["tracks"]
    assert tracks["dropped"] > 0 and tracks["tracks_ok"] > 0, tracks
    for reason in ("drop_json", "drop_version", "drop_non_finite", "drop_frame", "drop_range"):
        assert tracks.get(reason, 0) > 0, (reason, tracks)
    assert tracks.get("oversize", 0) > 0, tracks
    mission = load_mission(MISSION)
    verdict = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv", mission,
                        goal_slack=MOCK_GOAL_SLACK)
    assert verdict.reached_goal and not verdict.contact, verdict
    assert tracks["drop_table_full"] > 0  # id churn far away: refused, the real track kept
    assert max(rss) - rss[0] < 64 * 1024, rss  # memory bounded: < 64 MiB growth under the flood
    # bad messages are logged too, not only counted: track_counters events carry the reasons
    got = assert_log_readable(log, summary=True)
    counters = [e for e in got["events"] if e["event"] == "track_counters"]
    assert counters, "no track_counters event in events.jsonl"
    logged = json.dumps(counters[-1])
    for reason in ("drop_json", "drop_non_finite", "oversize"):
        assert reason in logged, (reason, counters[-1])
    figures = {"flood_datagrams": sent[0] if sent else 0, "flood_s": round(flood_s, 2),
               "rss_kib": [rss[0], max(rss)],
               **setpoint_figures(log / "vehicle", 50.0), "tracks": tracks,
               "track_to_setpoint": summary["track_to_setpoint"]}
    (log / "e2e_figures.json").write_text(json.dumps(figures, indent=2))
    print("\nflood figures:", json.dumps(figures))


@pytest.mark.slow
def test_paper_single_dynamic_full_flight(tmp_path: Path) -> None:
    mission_path = ROOT / "missions" / "paper_single_dynamic.yaml"
    log = tmp_path / "log"
    tp = free_udp_port()
    with mock_vehicle(log / "vehicle", tp, mission=mission_path) as ready:
        proc = run(fly_args(ready, tp, log, "--on-exit", "hold", mission=mission_path), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    mission = load_mission(mission_path)
    verdict = judge_run(log / "vehicle" / "trajectory.csv", log / "vehicle" / "obstacles.csv", mission,
                        goal_slack=MOCK_GOAL_SLACK)
    assert verdict.reached_goal and not verdict.contact, verdict
    summary = json.loads((log / "summary.json").read_text())
    print("\npaper_single_dynamic figures:", json.dumps({**setpoint_figures(log / "vehicle", 50.0),
          "track_to_setpoint": summary["track_to_setpoint"]}))
