"""A fleet on PX4 SITL: two SIH quadrotors, each flown by its own `vosc fly-mission
--vehicle ID`, sharing their states (--share) and avoiding each other reciprocally.

SIH starts every instance at the same home, and each PX4 has its local origin there; the
fleet mission puts the two homes 30 m apart, and each service moves its positions into the
shared frame with `--origin` (docs/fleet.md). Judged from SIH's truth, moved the same way:
both at their goals, the two bodies never closer than touching. Real time: ~40 s.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.px4.test_fly_sitl import _free_udp_port
from vosc_mission.fleet.mission import load_fleet
from vosc_mission.sim import metrics

pytestmark = [pytest.mark.px4, pytest.mark.e2e, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
PAIR = ROOT / "tests" / "data" / "fleet_pair_offset.yaml"
INSTANCES = {"a": 3, "b": 4}  # PX4 SITL instances (0-9), one per vehicle
SETTLE_M = 1.0  # m, the settled-hover arrival rule's radius (core/goal.py)
ESTIMATE_ERROR_M = 1.3  # m, p99 of PX4's estimate against SIH's truth (docs/px4-sitl.md)


def test_two_px4_vehicles_swap_sides_without_contact(px4_sitl, tmp_path: Path) -> None:
    fleet = load_fleet(PAIR)
    ids = fleet.ids
    homes = {v.id: np.array([v.mission.start[0], v.mission.start[1], 0.0])
             for v in fleet.vehicles}
    started = {i: px4_sitl(INSTANCES[i], estimate=False) for i in ids}
    tracks = {i: _free_udp_port() for i in ids}
    procs = {}
    for i in ids:
        args = [sys.executable, "-m", "vosc_mission.cli", "fly-mission", str(PAIR),
                "--vehicle", i, "--connect", started[i][0].mavsdk_url,
                "--tracks", f"udp://127.0.0.1:{tracks[i]}", "--log", str(tmp_path / i),
                "--origin", ",".join(f"{x:g}" for x in homes[i]), "--on-exit", "hold",
                "--ready-timeout", "60", "--quiet"]
        for j in ids:
            if j != i:
                args += ["--share", f"udp://127.0.0.1:{tracks[j]}"]
        procs[i] = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
    results = {i: (p.communicate(timeout=300), p.returncode) for i, p in procs.items()}
    for i, ((out, err), code) in results.items():
        assert code == 0, f"{i}: exit {code}\n{out}\n{err}"

    # SIH's truth of both, in the shared frame, on one clock (UNIX time)
    rows = {i: started[i][1].rows() for i in ids}
    t0 = max(r[0, 0] for r in rows.values())
    t1 = min(r[-1, 0] for r in rows.values())
    t = np.arange(t0, t1, 0.02)
    pos = np.stack([np.column_stack([np.interp(t, rows[i][:, 0], rows[i][:, c])
                                     for c in (1, 2, 3)]) + homes[i] for i in ids], axis=1)
    radius = fleet.body_radius
    c = metrics.clearance(t - t0, pos[:, 0], pos[:, 1:], radius[1:], float(radius[0]))
    print(f"PX4 SITL pair: closest by SIH's truth {c.min_clearance_m:.2f} m")
    assert not c.contact, c
    for k, v in enumerate(fleet.vehicles):  # at its goal as PX4 estimates it, so by truth
        goal = np.linalg.norm(pos[:, k] - v.mission.goal, axis=1).min()
        assert goal <= max(v.mission.planner.goal_tolerance, SETTLE_M) + ESTIMATE_ERROR_M, (
            v.id, goal)
