"""Check a run directory's flight.mcap against its CSV/JSONL files with the `mcap` reader:
the channels, their schemas, the message counts and the values, row by row."""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from pathlib import Path

from mcap.reader import make_reader

from vosc_mission.mcaplog import CHANNELS
from vosc_mission.viz.recorder import SCENE_HZ

STATE_TOL = 1e-4  # m, m/s: the CSVs hold 4 (service) or 6 (simulator) decimals


def read_mcap(path: Path) -> dict:
    """{"messages": {topic: [decoded, ...]}, "log_times": {topic: [ns]}, "schemas": {topic:
    name}, "counts": {topic: n} (the file's statistics), "metadata": {name: dict}}."""
    out: dict = {"messages": {}, "log_times": {}, "schemas": {}, "counts": {}, "metadata": {}}
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary"
        for ch in summary.channels.values():
            out["schemas"][ch.topic] = summary.schemas[ch.schema_id].name
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
            json.loads(summary.schemas[ch.schema_id].data)  # a real JSON schema
            assert ch.message_encoding == "json"
            out["counts"][ch.topic] = summary.statistics.channel_message_counts.get(ch.id, 0)
            out["messages"][ch.topic], out["log_times"][ch.topic] = [], []
        for _, ch, msg in reader.iter_messages(log_time_order=False):
            out["messages"][ch.topic].append(json.loads(msg.data))
            out["log_times"][ch.topic].append(msg.log_time)
        for rec in reader.iter_metadata():
            out["metadata"][rec.name] = dict(rec.metadata)
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _close(a: list, b: list[str], what: str) -> None:
    assert len(a) == len(b), what
    for x, y in zip(a, b, strict=True):
        assert (x is None and y == "") or abs(x - float(y)) <= STATE_TOL, (what, a, b)


def check_run(run: Path, service: bool, scene: bool = True,
              scene_period: float | None = None) -> dict:
    """Assert flight.mcap holds what the CSVs hold, and (`scene`: a run of the simulator or
    the service's loop) a scene that matches them; returns read_mcap's result."""
    m = read_mcap(run / "flight.mcap")
    assert set(m["schemas"]) == set(CHANNELS), m["schemas"]
    assert {t: s for t, s in m["schemas"].items()} == {t: c[0] for t, c in CHANNELS.items()}
    for topic, msgs in m["messages"].items():
        assert m["counts"][topic] == len(msgs), topic
    traj = _rows(run / "trajectory.csv")
    for topic in ("/vehicle/state", "/command", "/planner/decision"):
        assert len(m["messages"][topic]) == len(traj), (topic, len(m["messages"][topic]), len(traj))
    for row, state, cmd, dec in zip(traj, m["messages"]["/vehicle/state"],
                                    m["messages"]["/command"], m["messages"]["/planner/decision"],
                                    strict=True):
        assert abs(state["t"] - float(row["t"])) <= STATE_TOL
        _close(state["position"], [row["x"], row["y"], row["z"]], "position")
        _close(state["velocity"], [row["vx"], row["vy"], row["vz"]], "velocity")
        _close(cmd["velocity"], [row["cmd_vx"], row["cmd_vy"], row["cmd_vz"]], "command")
        assert dec["mode"] == row["mode"] and dec["threats"] == int(row["threats"])
        assert dec["replanned"] == bool(int(row["replanned"]))
        assert dec["sensed"] == int(row["sensed"])
    times = m["log_times"]["/vehicle/state"]
    assert times == sorted(times), "vehicle states out of clock order"
    obs = _rows(run / "obstacles.csv")
    per_t = Counter(r["t"] for r in obs)
    got = m["messages"]["/obstacles"]
    assert len(got) == len(per_t), (len(got), len(per_t))
    assert sum(len(g["obstacles"]) for g in got) == len(obs)
    flat = [o for g in got for o in g["obstacles"]]
    for row, o in zip(obs, flat, strict=True):
        assert o["id"] == row["id"]
        _close(o["position"], [row["x"], row["y"], row["z"]], "obstacle position")
        assert abs(o["radius"] - float(row["radius"])) <= STATE_TOL
        if "vx" in row:
            _close(o["velocity"], [row["vx"], row["vy"], row["vz"]], "obstacle velocity")
    summary = json.loads((run / "summary.json").read_text())
    assert json.loads(m["metadata"]["summary"]["json"]) == summary
    if service:
        tracks = _rows(run / "tracks.csv")
        assert len(m["messages"]["/tracks"]) == len(tracks)
        for row, tr in zip(tracks, m["messages"]["/tracks"], strict=True):
            assert tr["id"] == row["id"]
            _close(tr["position"], [row["x"], row["y"], row["z"]], "track position")
        events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
        assert [e["event"] for e in m["messages"]["/events"]] == [e["event"] for e in events]
        assert m["metadata"]["clock"]["log_time"] == "unix"
    else:
        names = [e["event"] for e in m["messages"]["/events"]]
        assert names[0] == "start" and names[-1] == "end"
        assert m["metadata"]["clock"]["log_time"] == "mission_time"
        assert times[0] == 0
    if scene:
        check_scene(m, [float(r["t"]) for r in traj], scene_period or SCENE_PERIOD_S)
    return m


SCENE_PERIOD_S = 1.0 / SCENE_HZ  # the simulator's, and a flight's while a live view serves
MAX_OBSTACLES = 24  # vosc_mission.viz.recorder.MAX_OBSTACLES: the nearest ones drawn


def check_scene(m: dict, mission_t: list[float], period: float = 0.1) -> None:
    """The scene channels against the vehicle and obstacle channels of the same file: one
    /scene and one /planner/cones per `period` s of mission time, the vehicle where its state
    says, each obstacle at its logged centre and radius, each cone with its apex on the
    vehicle, its axis at the obstacle and the half-angle asin(R~/d)."""
    msgs, times = m["messages"], m["log_times"]
    scenes, cones = msgs["/scene"], msgs["/planner/cones"]
    span = mission_t[-1] - mission_t[0]
    assert abs(len(scenes) - (span / period + 1)) <= 2, (len(scenes), span, period)
    assert len(cones) == len(scenes) and times["/planner/cones"] == times["/scene"]
    assert len(msgs["/scene/global"]) >= 1 and times["/scene/global"][0] <= times["/scene"][0]
    states = dict(zip(times["/vehicle/state"], msgs["/vehicle/state"], strict=True))
    obstacles = dict(zip(times["/obstacles"], msgs["/obstacles"], strict=True))
    for ns, scene, cone in zip(times["/scene"], scenes, cones, strict=True):
        assert [d["type"] for d in scene["deletions"]] == [1]  # the topic is cleared first
        ents = {e["id"]: e for e in scene["entities"]}
        pos = states[ns]["position"]
        _near(ents["vehicle"]["spheres"][0]["pose"]["position"], pos, "vehicle")
        seen = {o["id"]: o for o in obstacles[ns]["obstacles"]} if ns in obstacles else {}
        drawn = {k.split("/", 1)[1]: e for k, e in ents.items() if k.startswith("obstacle/")}
        assert set(drawn) == set(seen) or (len(drawn) == MAX_OBSTACLES and set(drawn) < set(seen))
        for oid, e in drawn.items():
            _near(e["spheres"][0]["pose"]["position"], seen[oid]["position"], oid)
            assert abs(e["spheres"][0]["size"]["x"] - 2 * seen[oid]["radius"]) < 1e-6
            assert e["spheres"][1]["size"]["x"] > e["spheres"][0]["size"]["x"]  # R~ > R
        assert {f"cone/{c['id']}" for c in cone["cones"]} == {k for k in ents if k.startswith("cone/")}
        for c in cone["cones"]:
            _near(c["apex"], pos, "cone apex")
            d = [a - b for a, b in zip(seen[c["id"]]["position"], pos, strict=True)]
            dist = sum(x * x for x in d) ** 0.5
            assert abs(c["distance"] - dist) < 1e-3
            assert sum(a * b / dist for a, b in zip(c["axis"], d, strict=True)) > 1 - 1e-3
            assert c["radius"] > seen[c["id"]]["radius"] and c["distance"] > c["radius"]
            assert abs(math.radians(c["half_angle_deg"]) - math.asin(c["radius"] / dist)) < 1e-3


def _near(a: dict | list, b: list, what: str) -> None:
    a = [a["x"], a["y"], a["z"]] if isinstance(a, dict) else a
    assert all(abs(x - y) <= 1e-3 for x, y in zip(a, b, strict=True)), (what, a, b)
