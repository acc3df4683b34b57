"""A fleet flown by its own services: the mock runs every vehicle of a fleet mission in one
process (one MAVLink port each, the truth of all in one log), and one `vosc fly-mission
--vehicle ID` per vehicle flies it, publishing its state to its peers (--share) and
taking theirs as cooperative tracks. Each test its own free ports; ideal plant."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.test_fly_mission import VOSC, free_udp_port
from vosc_mission.fleet.mission import load_fleet
from vosc_mission.sim import metrics
from vosc_mission.vehicle.mock.fleet import read_vehicles
from vosc_mission.vehicle.mock.process import start_mock

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
SWAP_4 = ROOT / "missions" / "fleet_swap_4.yaml"
PAIR_OFFSET = ROOT / "tests" / "data" / "fleet_pair_offset.yaml"


def _columns(path: Path, *names: str, where=None) -> np.ndarray:
    with path.open() as fh:
        rows = [r for r in csv.DictReader(fh) if where is None or where(r)]
    return np.array([[float(r[n]) for n in names] for r in rows], float).reshape(-1, len(names))


def _fly_fleet(mission: Path, log: Path, home_origins: bool = False,
               timeout: float = 240.0) -> tuple[dict, list]:
    """Start the fleet mock and one service per vehicle; wait for them all. Returns
    ({id: (exit code, stdout, stderr)}, ids). home_origins: each mock vehicle's local
    origin at its home (as PX4's), each service told it with --origin."""
    fleet = load_fleet(mission)
    ids = fleet.ids
    sdk = {i: free_udp_port() for i in ids}
    tracks = {i: free_udp_port() for i in ids}
    services: dict[str, subprocess.Popen] = {}
    with start_mock(mission=str(mission), plant="ideal", log=str(log / "mock"),
                    vehicle_connect=[f"{i}=127.0.0.1:{sdk[i]}" for i in ids],
                    vehicle_tracks=[f"{i}=127.0.0.1:{tracks[i]}" for i in ids],
                    vehicle_origins="home" if home_origins else None,
                    stderr=subprocess.DEVNULL) as mock:
        assert sorted(mock.ready["vehicles"]) == sorted(ids)
        homes = {v.id: f"{v.mission.start[0]:g},{v.mission.start[1]:g},0"
                 for v in fleet.vehicles}
        try:
            for i in ids:
                args = [*VOSC, "fly-mission", str(mission), "--vehicle", i,
                        "--connect", f"udpin://127.0.0.1:{sdk[i]}",
                        "--tracks", f"udp://127.0.0.1:{tracks[i]}", "--log", str(log / i),
                        "--on-exit", "hold", "--quiet"]
                if home_origins:
                    args += ["--origin", homes[i]]
                for j in ids:
                    if j != i:
                        args += ["--share", f"udp://127.0.0.1:{tracks[j]}"]
                services[i] = subprocess.Popen(args, stdout=subprocess.PIPE,
                                               stderr=subprocess.PIPE, text=True)
            results = {}
            for i, proc in services.items():
                out, err = proc.communicate(timeout=timeout)
                results[i] = (proc.returncode, out, err)
            return results, list(ids)
        finally:
            for proc in services.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()


@pytest.mark.slow
def test_four_services_swap_on_the_mock_without_contact(tmp_path: Path) -> None:
    _check_fleet_flight(SWAP_4, tmp_path, home_origins=False)


@pytest.mark.slow
def test_a_pair_with_their_origins_at_home_flies_in_the_shared_frame(tmp_path: Path) -> None:
    """PX4's frames: each vehicle's local origin at its own home, 10 m or more from the
    fleet's origin; --origin brings every position into the shared frame."""
    _check_fleet_flight(PAIR_OFFSET, tmp_path, home_origins=True)
    for i in ("a", "b"):  # the service flew in the shared frame from its first position
        ready = [json.loads(line) for line in (tmp_path / i / "events.jsonl").read_text()
                 .splitlines() if '"ready"' in line][0]
        start = load_fleet(PAIR_OFFSET).vehicles[("a", "b").index(i)].mission.start
        np.testing.assert_allclose(ready["position_enu"][:2], start[:2], atol=0.01)


def _check_fleet_flight(mission: Path, tmp_path: Path, home_origins: bool) -> None:
    fleet = load_fleet(mission)
    results, ids = _fly_fleet(mission, tmp_path, home_origins)
    for i, (code, out, err) in results.items():
        assert code == 0, f"{i}: exit {code}\n{out}\n{err}"
        assert "goal reached" in out, out

    # The truth of all, from the mock's one log: every vehicle at its goal, no contact.
    t, order, pos = read_vehicles(tmp_path / "mock" / "vehicles.csv")
    assert order == fleet.ids and t.size > 100
    radius = fleet.body_radius
    gaps = []
    for k, v in enumerate(fleet.vehicles):
        goal_dist = np.linalg.norm(pos[:, k] - v.mission.goal, axis=1).min()
        assert goal_dist <= v.mission.planner.goal_tolerance + 0.5, (v.id, goal_dist)
        others = np.arange(len(ids)) != k
        c = metrics.clearance(t, pos[:, k], pos[:, others], radius[others], radius[k])
        assert not c.contact, (v.id, c)
        gaps.append(c.min_clearance_m)
    print(f"closest pair clearance by the mock's truth: {min(gaps):.2f} m")

    # Every service saw its three peers, in the shared frame: where vehicle i's service
    # put peer j matches where j's own service was at that moment (UNIX time).
    for i in ids:
        own = _columns(tmp_path / i / "trajectory.csv", "t", "sent_unix")
        for j in ids:
            if j == i:
                continue
            seen = _columns(tmp_path / i / "obstacles.csv", "t", "x", "y", "z",
                            where=lambda r, j=j: r["id"] == j)
            assert len(seen) > 10, f"{i} never planned against its peer {j}"
            unix = np.interp(seen[:, 0], own[:, 0], own[:, 1])
            truth = _columns(tmp_path / j / "trajectory.csv", "sent_unix", "x", "y", "z")
            inside = (unix > truth[0, 0]) & (unix < truth[-1, 0])
            assert inside.sum() > 10, (i, j)
            at = np.column_stack([np.interp(unix[inside], truth[:, 0], truth[:, c])
                                  for c in (1, 2, 3)])
            err = np.linalg.norm(seen[inside, 1:] - at, axis=1)
            assert np.median(err) < 0.3, (i, j, float(np.median(err)))
        summary = json.loads((tmp_path / i / "summary.json").read_text())
        assert summary["tracks"]["tracks_ok"] > 0
