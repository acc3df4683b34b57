"""Faults on PX4 SITL mid-avoidance, on the head-on mission: what PX4 did, what the service
did, the outcome.

Each case flies missions/cases/head_on.yaml (5 m/s; the obstacle, 2 m radius at 3 m/s, is
closest at t ~ 11.6 s) through a `Relay` (tests/px4/faults.py) on PX4's API port, injects
its fault at mission time FAULT_T_S (the obstacle ~10 m ahead, the planner deflecting),
then watches PX4 for OBSERVE_S more: its flight modes and STATUSTEXT on the API link (seen
even after the service died), its local position against the mission's obstacles, SIH's
truth. The shared GCS port 14550 is never bound. Each record is printed and, with
VOSC_FAULTS_OUT=FILE, appended to FILE as one JSON line (docs/robustness.md's table).

The default suite keeps one cheap case (the 0.5 s link cut: PX4 and the service ride it
out); the rest run under `-m slow`.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.px4.faults import (
    Relay,
    TrackSender,
    clearance,
    events,
    free_udp_port,
    start_service,
    wait_event,
)
from vosc_mission.mission import load_mission

pytestmark = [pytest.mark.px4, pytest.mark.e2e]

ROOT = Path(__file__).resolve().parents[2]
HEAD_ON = ROOT / "missions" / "cases" / "head_on.yaml"
INSTANCE = 8
FAULT_T_S = 9.0  # mission time of the fault (s): the obstacle ~10 m ahead
OBSERVE_S = 15.0  # s watched after the fault
OF_LOSS_S = 1.0  # COM_OF_LOSS_T on this airframe
HEARTBEAT_S = 1.1  # PX4 heartbeats at 1 Hz on the API link: a mode change shows up to 1 s late
MAV_CMD_INJECT_FAILURE = 420
FAILURE_UNIT_SENSOR_GPS = 3
FAILURE_TYPE_OFF = 1
FAILURE_TYPE_OK = 0


class Flight:
    """One head-on flight through a relay on a fresh SITL instance."""

    def __init__(self, start, work: Path, *extra: str, virtual: bool = True) -> None:
        self.mission = load_mission(HEAD_ON)
        self.work = work
        self.relay = Relay(INSTANCE)
        self.sitl, self.truth = start(INSTANCE, estimate=False)
        self.tracks_port = free_udp_port()
        self.sender = None if virtual else TrackSender(self.mission, self.tracks_port)
        self.log = work / "log"
        self.proc = start_service(HEAD_ON, self.relay.url, self.log, *extra,
                                  tracks_port=self.tracks_port, virtual=virtual)
        self.t0 = float(wait_event(self.log, "offboard_started", 120.0, self.proc)["unix"])
        if self.sender is not None:
            self.sender.start(self.t0)

    def at(self, mission_t: float) -> float:
        """Sleep until mission time `mission_t` (s); the unix time then."""
        time.sleep(max(0.0, self.t0 + mission_t - time.time()))
        return time.time()

    def observe(self, t_fault: float, seconds: float = OBSERVE_S, until_exit: bool = False) -> dict:
        """Watch PX4 for `seconds` after the fault at unix `t_fault` (`until_exit`: or until
        2 s after the service ended); the record."""
        end = t_fault + seconds
        while time.time() < end:
            if until_exit and self.proc.poll() is not None:
                end = min(end, time.time() + 2.0)
            time.sleep(0.1)
        try:
            code = self.proc.wait(timeout=max(1.0, end + 30.0 - time.time()))
        except Exception:
            code = None
        est = self.relay.positions()
        after = est[(est[:, 0] >= t_fault) & (est[:, 0] <= end)]
        c, oid, ct = clearance(after, self.t0, self.mission)
        ev = events(self.log)  # every line parses (raises on a torn line)
        names = [e["event"] for e in ev]
        end_ev = next((e for e in ev if e["event"] == "end_of_mission"), None)
        out = (self.log.parent / "log.out").read_text().strip().splitlines()
        rec = {
            "exit": code,
            "service_said": out[-2] if len(out) >= 2 and out[-1].startswith("closest") else (
                out[-1] if out else ""),
            "reason": end_ev.get("reason") if end_ev else None,
            "events_after": [n for e, n in zip(ev, names, strict=True)
                             if float(e["unix"]) >= t_fault][:12],
            "px4_modes": self.relay.modes_after(t_fault),
            "px4_texts": self.relay.texts_after(t_fault)[:8],
            "min_clearance_after_m": round(c, 2), "closest_t_s": ct,
            "height_end_m": round(float(after[-1, 3]), 2) if len(after) else None,
            "summary": (self.log / "summary.json").exists(),
            "log_lines": len(ev),
        }
        return rec

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        if self.sender is not None and self.sender.stopped_at is None:
            self.sender.stop()
        self.relay.close()


def _record(case: str, rec: dict, work: Path) -> dict:
    rec = {"case": case, **rec}
    text = json.dumps(rec, default=float)
    (work / "fault.json").write_text(text)
    print(text)
    out = os.environ.get("VOSC_FAULTS_OUT")
    if out:
        with open(out, "a") as fh:
            fh.write(text + "\n")
    return rec


def _first(modes: list[tuple[float, str]], name: str) -> float | None:
    return next((t for t, m in modes if m == name), None)


def _left_offboard_after(modes: list[tuple[float, str]]) -> float | None:
    return next((t for t, m in modes[1:] if m != "OFFBOARD"), None)


@pytest.fixture
def flight(px4_sitl, tmp_path: Path):
    made: list[Flight] = []

    def fly(*extra: str, virtual: bool = True) -> Flight:
        f = Flight(px4_sitl, tmp_path, *extra, virtual=virtual)
        made.append(f)
        return f

    yield fly
    for f in made:
        f.close()


@pytest.mark.parametrize("seconds", [0.5])
def test_link_cut_briefly_is_ridden_out(flight, tmp_path: Path, seconds: float) -> None:
    f = flight("--on-exit", "hold")
    t = f.at(FAULT_T_S)
    f.relay.cut(seconds)
    rec = _record(f"link cut {seconds:g} s", f.observe(t, 25.0, until_exit=True), tmp_path)
    # under COM_OF_LOSS_T: PX4 stays in offboard; the service brakes, then flies on
    assert _left_offboard_after(rec["px4_modes"]) is None or rec["exit"] == 0, rec
    assert rec["exit"] == 0, rec
    assert "telemetry_stale" in rec["events_after"], rec


@pytest.mark.slow
@pytest.mark.parametrize("seconds", [2.0, 10.0])
def test_link_cut_longer_than_the_loss_timeouts(flight, tmp_path: Path, seconds: float) -> None:
    f = flight()
    t = f.at(FAULT_T_S)
    f.relay.cut(seconds)
    rec = _record(f"link cut {seconds:g} s", f.observe(t, max(OBSERVE_S, seconds + 12.0)),
                  tmp_path)
    left = _left_offboard_after(rec["px4_modes"])
    assert left is not None and left <= OF_LOSS_S + HEARTBEAT_S, rec  # PX4's offboard-loss failsafe
    assert rec["exit"] == 3 and "no position" in (rec["reason"] or ""), rec
    assert rec["summary"], rec


@pytest.mark.slow
@pytest.mark.parametrize("obl_act", [None, 5], ids=["defaults", "COM_OBL_RC_ACT=5"])
def test_sigkill_px4_fails_safe_and_a_restart_refuses_the_vehicle(
        flight, tmp_path: Path, obl_act: int | None) -> None:
    f = flight()
    if obl_act is not None:  # the offboard-loss action `vosc check` recommends (Hold)
        f.relay.param_set("COM_OBL_RC_ACT", obl_act)
    t = f.at(FAULT_T_S)
    f.proc.send_signal(signal.SIGKILL)
    rec = f.observe(t, OBSERVE_S)
    # a restarted service (systemd) finds the vehicle in the air: it must not take over
    log2 = tmp_path / "restart"
    t_restart = time.time()
    again = start_service(HEAD_ON, f.relay.url, log2, virtual=True)
    try:
        code2 = again.wait(timeout=90)
    finally:
        if again.poll() is None:
            again.kill()
    said = (tmp_path / "restart.out").read_text().strip().splitlines()
    rec["restart_exit"] = code2
    rec["restart_said"] = said[-1] if said else ""
    rec["px4_modes_during_restart"] = f.relay.modes_after(t_restart)
    rec = _record("SIGKILL, then a restart in the air" + (
        f" (COM_OBL_RC_ACT {obl_act})" if obl_act is not None else ""), rec, tmp_path)
    left = _left_offboard_after(rec["px4_modes"])
    assert left is not None and left <= OF_LOSS_S + HEARTBEAT_S, rec
    assert rec["exit"] == -signal.SIGKILL and not rec["summary"], rec
    assert code2 == 9, rec
    assert all(m != "OFFBOARD" for _, m in rec["px4_modes_during_restart"]), rec


@pytest.mark.slow
def test_sigterm_stops_offboard_and_lands(flight, tmp_path: Path) -> None:
    f = flight("--on-exit", "land")
    t = f.at(FAULT_T_S)
    f.proc.send_signal(signal.SIGTERM)
    rec = _record("SIGTERM (--on-exit land)", f.observe(t, 25.0), tmp_path)
    assert rec["exit"] == 10, rec
    assert _first(rec["px4_modes"], "LAND") is not None, rec
    assert rec["summary"], rec


@pytest.mark.slow
def test_track_feed_stopped_ends_the_mission(flight, tmp_path: Path) -> None:
    f = flight(virtual=False)
    t = f.at(FAULT_T_S)
    f.sender.stop()
    rec = _record("track feed stopped", f.observe(t, 20.0), tmp_path)
    assert rec["exit"] == 3 and "perception lost" in (rec["reason"] or ""), rec
    assert _left_offboard_after(rec["px4_modes"]) is not None, rec


@pytest.mark.slow
def test_gps_loss_injected(flight, tmp_path: Path) -> None:
    f = flight()
    f.relay.param_set("SYS_FAILURE_EN", 1)
    t = f.at(FAULT_T_S)
    f.relay.command_long(MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SENSOR_GPS, FAILURE_TYPE_OFF, 0)
    rec = f.observe(t, 25.0)
    acks = [(round(a - t, 2), r) for a, c, r in f.relay.view.acks
            if c == MAV_CMD_INJECT_FAILURE and a >= t]
    rec["inject_ack"] = acks[:1]
    rec = _record("GPS lost (MAV_CMD_INJECT_FAILURE)", rec, tmp_path)
    f.relay.command_long(MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SENSOR_GPS, FAILURE_TYPE_OK, 0)
    assert rec["exit"] is not None, rec  # the service ended, whatever PX4 chose
    assert np.isfinite(rec["min_clearance_after_m"]), rec
    if not acks:  # measured on the SIH build: no COMMAND_ACK and no effect at all
        pytest.skip("this PX4 build ignores MAV_CMD_INJECT_FAILURE (no COMMAND_ACK): "
                    "SIH has no failure injector for its GPS")
    assert acks[0][1] == 0, rec  # MAV_RESULT_ACCEPTED
