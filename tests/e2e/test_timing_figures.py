"""timing_figures on a made-up flight log with known answers: the slot grid's jitter
leaves the track setpoints out, and the track setpoints are counted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tests.e2e.timing_figures import run_figures


def _log(d: Path, sent: np.ndarray, by: list[str], kernel_delay_s: float = 0.0002) -> Path:
    (d / "vehicle").mkdir(parents=True)
    rows = ["t,sent_unix,sent_by"] + [f"{s - sent[0] + 0.1:.6f},{s:.6f},{b}" for s, b in zip(sent, by, strict=True)]
    (d / "trajectory.csv").write_text("\n".join(rows) + "\n")
    kernel = sent + kernel_delay_s
    sp = ["t,kernel_time,recv_time"] + [f"{k - sent[0] + 0.1:.6f},{k:.6f},{k + 0.0001:.6f}" for k in kernel]
    (d / "vehicle" / "setpoints.csv").write_text("\n".join(sp) + "\n")
    (d / "summary.json").write_text(json.dumps({
        "rate_hz_asked": 50.0, "goal_reached": True, "mission_time_s": 2.0,
        "interval_jitter": {}, "track_to_setpoint": {}, "decision": {}, "late_slots": 0}))
    return d


def test_track_setpoints_are_left_out_of_the_slot_jitter(tmp_path: Path) -> None:
    slots = 1_800_000_000.0 + 0.02 * np.arange(100)
    slots[50] += 0.003  # one slot 3 ms late: two intervals off by 3 ms
    tracks = slots[:-1:4] + 0.007  # a track setpoint 7 ms after every fourth slot
    sent = np.concatenate([slots, tracks])
    by = ["slot"] * slots.size + ["track"] * tracks.size
    order = np.argsort(sent)
    f = run_figures(_log(tmp_path / "a", sent[order], [by[i] for i in order]))
    assert f["setpoints_received"] == sent.size
    assert abs(f["slot_rate_received_hz"] - 50.0) < 0.1
    assert abs(f["jitter_max_kernel_ms"] - 3.0) < 0.01  # not the 7 / 13 ms of a track one
    assert f["jitter_p50_kernel_ms"] < 0.01
    assert abs(f["track_setpoint_rate_hz"] - tracks.size / (sent.max() - sent.min())) < 0.01
    assert abs(f["longest_gap_received_ms"] - 23.0) < 0.01  # the late slot after a full period
    assert abs(f["send_path_p50_ms"] - 0.2) < 0.01


def test_a_log_without_sent_by_is_all_slots(tmp_path: Path) -> None:
    sent = 1_800_000_000.0 + 0.02 * np.arange(60)
    d = _log(tmp_path / "b", sent, ["slot"] * sent.size)
    rows = (d / "trajectory.csv").read_text().splitlines()
    (d / "trajectory.csv").write_text("\n".join(r.rsplit(",", 1)[0] for r in rows) + "\n")
    f = run_figures(d)
    assert f["track_setpoint_rate_hz"] == 0.0
    assert f["jitter_max_kernel_ms"] < 0.01
