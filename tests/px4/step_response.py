"""Fly a velocity step script on a MAVSDK vehicle (PX4 SITL or the mock) and fit its response.

    python -m tests.px4.step_response --instance 5 --out DIR [--modes velocity,posvel]
    python -m tests.px4.step_response --report DIR
    python -m tests.px4.step_response --instance 5 --reference tests/data/px4_sitl_conformance.json

The first form starts one PX4 SITL (SIH) per mode, on instances 5, 6, ... (own ports),
takes off with `action.takeoff()` to 10 m, starts offboard and flies stepfit.IDENT_SCRIPT
with velocity-only setpoints (`set_velocity_ned`) or position + velocity feed-forward
setpoints (`set_position_velocity_ned`, the position integrated along the commanded
velocity), records SIH's true state, writes DIR/MODE-*.csv and DIR/fits.json, and kills
every PX4 it started. The second form reprints the tables of docs/px4-response.md from DIR.
The third flies the conformance script on one PX4 and stores what the mock-only half of
tests/px4/test_conformance.py compares the mock with.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tests.px4 import stepfit
from tests.px4.sitl import TRUTH_BASE_PORT, TruthRecorder, sitl_dir, start_sitl

TICK = 0.05  # s, setpoint period (MAVSDK re-sends the last one every 50 ms anyway)
MODES = ("velocity", "posvel")
CONFORMANCE_TAKEOFF_ALT = 5.0  # m
CONFORMANCE_PARAMS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR",
                      "MPC_ACC_HOR_MAX", "MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX", "MPC_JERK_AUTO",
                      "MPC_TILTMAX_AIR", "MIS_TAKEOFF_ALT")
REFERENCE_DT = 0.1  # s, grid of the stored reference velocity


@dataclass
class Flight:
    """What one scripted flight recorded. Times: UNIX s. NED m, m/s."""

    mode: str
    takeoff_cmd_time: float = math.nan  # when action.takeoff() returned
    takeoff_done_time: float = math.nan  # when the vehicle was within 0.3 m of its altitude
    t0: float = math.nan  # script start (offboard started)
    cmd: list[tuple[float, ...]] = field(default_factory=list)  # t, vn, ve, vd, pn, pe, pd
    telem: list[tuple[float, ...]] = field(default_factory=list)  # t, pn, pe, pd, vn, ve, vd
    params: dict[str, float] = field(default_factory=dict)  # read before arming

    def record(self, flown: np.ndarray) -> stepfit.Record:
        """stepfit.Record of this flight; flown: (N, 4) time, NED velocity."""
        cmd = np.array(self.cmd, float)[:, :4]
        return stepfit.Record(cmd=cmd, flown=flown, t0=self.t0)


def truth_ned(rows: np.ndarray) -> np.ndarray:
    """TruthRecorder ENU rows -> (N, 7) time, NED position, NED velocity."""
    return np.column_stack([rows[:, 0], rows[:, 2], rows[:, 1], -rows[:, 3],
                            rows[:, 5], rows[:, 4], -rows[:, 6]])


def _wait(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} within {timeout:g} s")
        time.sleep(0.05)


def fly(url: str, script: tuple[stepfit.Segment, ...], mode: str, takeoff_alt: float = 10.0,
        connect_timeout: float = 30.0, params: tuple[str, ...] = ()) -> Flight:
    """Connect to `url`, read the float parameters `params`, take off to `takeoff_alt` m
    (done when the altitude is within 0.3 m or the vehicle holds), fly `script` in
    offboard, then Hold."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    from vosc_mission.vehicle.mavsdk_link import route_mavsdk_log

    if mode not in MODES:
        raise ValueError(f"mode {mode!r} not in {MODES}")
    route_mavsdk_log()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(url)
    system = sdk.first_autopilot(connect_timeout)
    if system is None:
        raise TimeoutError(f"no autopilot on {url}")
    action, offboard, telem = Action(system), Offboard(system), Telemetry(system)
    param = Param(system)
    out = Flight(mode)

    def sample() -> tuple[float, ...]:
        pv = telem.position_velocity_ned()
        p, v = pv.position, pv.velocity
        row = (time.time(), p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s)
        out.telem.append(row)
        return row

    try:
        telem.set_rate_position_velocity_ned(50.0)
        _wait(lambda: (h := telem.health()).is_armable and h.is_local_position_ok, 60.0,
              "vehicle not armable")
        for name in params:
            out.params[name] = float(param.get_param_float(name))
        action.set_takeoff_altitude(float(takeoff_alt))
        action.arm()
        action.takeoff()
        out.takeoff_cmd_time = time.time()
        while True:
            row = sample()
            holding = "HOLD" in str(telem.flight_mode()) and row[0] - out.takeoff_cmd_time > 3.0
            if math.isnan(out.takeoff_done_time) and (-row[3] > takeoff_alt - 0.3 or holding):
                out.takeoff_done_time = row[0]
            if row[0] - out.takeoff_cmd_time > 60.0:
                raise TimeoutError("takeoff not done within 60 s")
            if math.isfinite(out.takeoff_done_time) and row[0] - out.takeoff_done_time > 3.0:
                break
            time.sleep(TICK)
        row = sample()
        pos = np.array(row[1:4], float)
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        if mode == "posvel":
            offboard.set_position_velocity_ned(PositionNedYaw(*map(float, pos), 0.0),
                                               VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        offboard.start()
        out.t0 = t_prev = time.time()
        end = out.t0 + stepfit.script_duration(script)
        while True:
            now = time.time()
            if now >= end:
                break
            v = stepfit.command_at(script, now - out.t0)
            pos = pos + stepfit.command_at(script, t_prev - out.t0) * (now - t_prev)
            t_prev = now
            if mode == "posvel":
                offboard.set_position_velocity_ned(PositionNedYaw(*map(float, pos), 0.0),
                                                   VelocityNedYaw(*map(float, v), 0.0))
            else:
                offboard.set_velocity_ned(VelocityNedYaw(*map(float, v), 0.0))
            out.cmd.append((now, *map(float, v), *map(float, pos)))
            sample()
            time.sleep(max(0.0, TICK - (time.time() - now)))
        v_end = np.array(script[-1].velocity, float)
        out.cmd.append((time.time(), *map(float, v_end), *map(float, pos)))
        offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        action.hold()
    finally:
        for plugin in (offboard, action, telem, param):
            plugin.destroy()
        sdk.destroy()
    return out


def _save(out_dir: Path, flight: Flight, truth: np.ndarray | None) -> None:
    head = "t,vn,ve,vd,pn,pe,pd"
    np.savetxt(out_dir / f"{flight.mode}-cmd.csv", np.array(flight.cmd), delimiter=",",
               header=head, comments="")
    np.savetxt(out_dir / f"{flight.mode}-telemetry.csv", np.array(flight.telem), delimiter=",",
               header="t,pn,pe,pd,vn,ve,vd", comments="")
    if truth is not None:
        np.savetxt(out_dir / f"{flight.mode}-truth.csv", truth, delimiter=",",
                   header="t,pn,pe,pd,vn,ve,vd", comments="")
    meta = {"mode": flight.mode, "t0": flight.t0, "takeoff_cmd_time": flight.takeoff_cmd_time,
            "takeoff_done_time": flight.takeoff_done_time}
    (out_dir / f"{flight.mode}-meta.json").write_text(json.dumps(meta, indent=1))


def _load(out_dir: Path, mode: str) -> tuple[stepfit.Record, np.ndarray, dict]:
    meta = json.loads((out_dir / f"{mode}-meta.json").read_text())
    cmd = np.loadtxt(out_dir / f"{mode}-cmd.csv", delimiter=",", skiprows=1)
    truth_file = out_dir / f"{mode}-truth.csv"
    src = truth_file if truth_file.exists() else out_dir / f"{mode}-telemetry.csv"
    truth = np.loadtxt(src, delimiter=",", skiprows=1)
    rec = stepfit.Record(cmd=cmd[:, :4], flown=truth[:, [0, 4, 5, 6]], t0=float(meta["t0"]))
    return rec, truth, meta


def takeoff_profile(truth: np.ndarray, meta: dict) -> dict:
    """Takeoff figures from the NED truth: time to 90 % / within 0.3 m, peak climb (m/s)."""
    t, alt = truth[:, 0] - meta["takeoff_cmd_time"], -truth[:, 3]
    m = (t >= -1.0) & (t <= meta["t0"] - meta["takeoff_cmd_time"])
    t, alt, climb = t[m], alt[m], -truth[m, 6]
    target = float(np.median(alt[t > t.max() - 2.0]))
    lift = np.flatnonzero(alt > 0.1)
    at90 = np.flatnonzero(alt >= 0.9 * target)
    near = np.flatnonzero(alt >= target - 0.3)
    return {"altitude_m": target, "liftoff_s": float(t[lift[0]]) if len(lift) else math.nan,
            "t90_s": float(t[at90[0]]) if len(at90) else math.nan,
            "within_0.3m_s": float(t[near[0]]) if len(near) else math.nan,
            "max_climb_m_s": float(np.max(climb)),
            "overshoot_m": float(np.max(alt) - target)}


def analyse(out_dir: Path, modes: list[str]) -> dict:
    """Fits, tracking and takeoff figures of the flights saved in out_dir."""
    result: dict = {}
    for mode in modes:
        rec, truth, meta = _load(out_dir, mode)
        result[mode] = {
            "steps": [f.row() for f in stepfit.step_fits(rec)],
            "tracking": stepfit.tracking(rec).row(),
            "takeoff": takeoff_profile(truth, meta),
        }
    (out_dir / "fits.json").write_text(json.dumps(result, indent=1))
    return result


SUMMARY_KEYS = ("dead_time", "tau", "t10", "t90", "overshoot_pct", "ratio_5s", "max_accel")


def summary_rows(result: dict) -> list[str]:
    """One markdown row per flight and axis group: min-max (median) of every step figure."""
    lines = ["| flight | axes | dead time s | tau s | t10 s | t90 s | overshoot % "
             "| ratio at 5 s | max accel m/s^2 |", "|---|---|---|---|---|---|---|---|---|"]
    for mode, r in result.items():
        for group, axes in (("horizontal", ("north", "east")), ("vertical", ("down",))):
            steps = [s for s in r["steps"] if s["axis"] in axes]
            cells = []
            for key in SUMMARY_KEYS:
                x = np.array([s[key] for s in steps], float)
                x = x[np.isfinite(x)]
                fmt = "{:.0f}" if key == "overshoot_pct" else "{:.2f}"
                cells.append(f"{fmt.format(x.min())}-{fmt.format(x.max())} "
                             f"({fmt.format(np.median(x))})" if len(x) else "-")
            lines.append(f"| {mode} | {group} | " + " | ".join(cells) + " |")
    return lines


def markdown(result: dict) -> str:
    """The tables of docs/px4-response.md: the summary, then every step."""
    lines = [*summary_rows(result), ""]
    for mode, r in result.items():
        lines += [f"### {mode}", "",
                  "| axis | step m/s | flown before | dead time s | tau s | gain | t10 s | t90 s "
                  "| overshoot % | ratio at 5 s | max accel m/s^2 | fit rms |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for s in r["steps"]:
            lines.append(
                f"| {s['axis']} | {s['v_from']:+.0f} -> {s['v_to']:+.0f} | {s['v_before']:+.2f} "
                f"| {s['dead_time']:.2f} | {s['tau']:.2f} | {s['gain']:.2f} | {s['t10']:.2f} "
                f"| {s['t90']:.2f} | {s['overshoot_pct']:.0f} | {s['ratio_5s']:.2f} "
                f"| {s['max_accel']:.1f} | {s['rms_fit']:.3f} |")
        tr = r["tracking"]
        lines += ["", f"tracking: error p50 {tr['err_p50']:.2f} m/s, p99 {tr['err_p99']:.2f} m/s, "
                  f"p99 >= 2 s after a step {tr['err_p99_settled']:.2f} m/s, speed overshoot "
                  f"{tr['speed_overshoot_pct']:.0f} % (horizontal {tr['horizontal_overshoot_pct']:.0f} %)",
                  f"takeoff: {json.dumps({k: round(v, 2) for k, v in r['takeoff'].items()})}", ""]
    return "\n".join(lines)


def summary(flight: Flight, flown: np.ndarray) -> dict:
    """What the conformance test compares: the flown velocity on the script-time grid,
    the step fits, the takeoff figures and the parameters. flown: (N, 7) NED rows."""
    rec = flight.record(flown[:, [0, 4, 5, 6]])
    t, v = stepfit.resample(rec, REFERENCE_DT)
    meta = {"t0": flight.t0, "takeoff_cmd_time": flight.takeoff_cmd_time}
    return {"t": np.round(t, 3).tolist(), "v": np.round(v, 3).tolist(),
            "steps": [f.row() for f in stepfit.step_fits(rec)],
            "takeoff": takeoff_profile(flown, meta), "params": flight.params}


def fly_conformance(url: str) -> Flight:
    """The conformance flight (velocity-only setpoints) on a vehicle at `url`."""
    return fly(url, stepfit.CONFORMANCE_SCRIPT, "velocity", CONFORMANCE_TAKEOFF_ALT,
               params=CONFORMANCE_PARAMS)


def record_reference(instance: int, path: Path) -> dict:
    """Fly the conformance script on PX4 SITL `instance` and store its summary at `path`."""
    ref = summary(*fly_on_sitl(instance, fly_conformance))
    path.write_text(json.dumps(ref, separators=(",", ":")) + "\n")
    return ref


def fly_on_sitl(instance: int, flight_of: Callable[[str], Flight]) -> tuple[Flight, np.ndarray]:
    """Start PX4 SITL `instance` (fresh work dir, own ports), fly `flight_of(mavsdk_url)` on
    it while recording SIH's truth, stop it; (the flight, the truth as truth_ned rows)."""
    truth = TruthRecorder(TRUTH_BASE_PORT + instance)
    sitl = None
    try:
        sitl = start_sitl(Path(tempfile.mkdtemp(prefix=f"px4-{instance}-")), instance)
        flight = flight_of(sitl.mavsdk_url)
        time.sleep(0.5)  # the truth's last rows
        return flight, truth_ned(truth.rows())
    finally:
        if sitl is not None:
            sitl.stop()
        truth.close()


def _fly_sitl(instance: int, mode: str, out_dir: Path, results: dict) -> None:
    try:
        flight, truth = fly_on_sitl(instance, lambda url: fly(url, stepfit.IDENT_SCRIPT, mode))
        _save(out_dir, flight, truth)
        results[mode] = "ok"
    except Exception as exc:  # reported by main
        results[mode] = f"{type(exc).__name__}: {exc}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.px4.step_response", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--instance", type=int, default=5, help="first PX4 instance (default 5)")
    p.add_argument("--modes", default=",".join(MODES), help="velocity,posvel (one PX4 each)")
    p.add_argument("--out", type=Path, help="output directory")
    p.add_argument("--report", type=Path, metavar="DIR", help="only re-analyse DIR")
    p.add_argument("--reference", type=Path, metavar="JSON",
                   help="fly the conformance script on one PX4 and store it in JSON")
    ns = p.parse_args(argv)
    if ns.reference is not None:
        ref = record_reference(ns.instance, ns.reference)
        print(json.dumps({"takeoff": ref["takeoff"], "params": ref["params"]}))
        return 0
    modes = [m for m in ns.modes.split(",") if m]
    if ns.report is not None:
        print(markdown(analyse(ns.report, [m for m in modes
                                           if (ns.report / f"{m}-meta.json").exists()])))
        return 0
    if ns.out is None:
        p.error("--out DIR is needed to fly")
    if sitl_dir() is None:
        print("PX4 SITL not found (../shared/px4-sitl)", file=sys.stderr)
        return 2
    ns.out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    threads = [threading.Thread(target=_fly_sitl, args=(ns.instance + i, m, ns.out, results))
               for i, m in enumerate(modes)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for m in modes:
        print(f"{m}: {results.get(m)}", file=sys.stderr)
    ok = [m for m in modes if results.get(m) == "ok"]
    if ok:
        print(markdown(analyse(ns.out, ok)))
    return 0 if len(ok) == len(modes) else 1


if __name__ == "__main__":
    raise SystemExit(main())
