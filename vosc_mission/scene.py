"""A run's 3D scene at one instant, drawn from its flight.mcap with matplotlib (a PNG; the
still that stands in for a Foxglove 3D panel). Units m, m/s, s; frame local ENU.

At the chosen instant (default: the closest approach, the smallest centre distance minus
obstacle radius over the obstacles logged): the path flown so far and the rest, each
obstacle as a sphere of its radius with its velocity arrow and its path so far, the
vehicle with its flown velocity and its command. Reads only the `mcap` file; one cut
short by a crash (no summary) is streamed up to its torn end.
"""

from __future__ import annotations

import contextlib
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vosc_mission.sim.metrics import RunLogError

ARROW_S = 1.0  # s: velocity arrows are drawn as the distance covered in this time
MAX_SPHERES = 24  # nearest obstacles drawn as spheres at the instant


@dataclass(frozen=True)
class SceneLog:
    t: np.ndarray  # (K,) s mission time
    position: np.ndarray  # (K, 3) m
    velocity: np.ndarray  # (K, 3) m/s
    command: np.ndarray  # (K, 3) m/s
    mode: tuple[str, ...]
    obstacles: tuple[tuple[float, list[dict]], ...]  # (t, [{id, position, velocity, radius}])
    name: str


def read_scene(path: str | Path) -> SceneLog:
    """The vehicle and obstacle channels of a flight.mcap. Raises RunLogError."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    rows: dict[str, list] = {"/vehicle/state": [], "/command": [], "/planner/decision": [],
                             "/obstacles": []}
    name = Path(path).parent.name
    try:
        with open(path, "rb") as fh:
            try:
                _collect(make_reader(fh), rows)
            except Exception:  # noqa: BLE001 - no summary (a crash), or damage: stream it
                rows = {topic: [] for topic in rows}
                fh.seek(0)
                with contextlib.suppress(Exception):
                    _stream(fh, rows)  # up to the torn end
                if not rows["/vehicle/state"]:
                    raise McapError("no readable vehicle state") from None
            with contextlib.suppress(Exception):
                fh.seek(0)
                for rec in make_reader(fh).iter_metadata():
                    if rec.name == "summary":
                        name = json.loads(rec.metadata.get("json", "{}")).get("mission", name)
    except (OSError, McapError, ValueError, struct.error, KeyError, TypeError) as e:
        raise RunLogError(f"{path}: cannot read the MCAP log ({type(e).__name__}: {e})") from None
    try:
        return _scene(rows, name, path)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise RunLogError(f"{path}: malformed message ({type(e).__name__}: {e})") from None


def _collect(reader, rows: dict[str, list]) -> None:
    for _, ch, msg in reader.iter_messages(topics=list(rows)):
        rows[ch.topic].append(json.loads(msg.data))


def _stream(fh, rows: dict[str, list]) -> None:
    """Messages record by record (StreamReader), for a file without its summary."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    for rec in StreamReader(fh, skip_magic=False).records:
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message) and topics.get(rec.channel_id) in rows:
            rows[topics[rec.channel_id]].append(json.loads(rec.data))


def _scene(rows: dict[str, list], name: str, path: str | Path) -> SceneLog:
    states, cmds, decs = (
        [r for r in rows[topic] if r.get("t") is not None]
        for topic in ("/vehicle/state", "/command", "/planner/decision"))
    n = min(len(states), len(cmds), len(decs))
    if n < 2:
        raise RunLogError(f"{path}: fewer than 2 vehicle states")
    return SceneLog(
        t=np.array([s["t"] for s in states[:n]], float),
        position=_vectors(states[:n], "position"), velocity=_vectors(states[:n], "velocity"),
        command=_vectors(cmds[:n], "velocity"),
        mode=tuple(d["mode"] for d in decs[:n]),
        obstacles=tuple((o["t"], o["obstacles"]) for o in rows["/obstacles"]
                        if o.get("t") is not None),
        name=str(name),
    )


def _vectors(records: list[dict], key: str) -> np.ndarray:
    return np.array([[np.nan if c is None else c for c in r[key]] for r in records], float)


def closest_approach(log: SceneLog) -> float:
    """Mission time (s) of the smallest centre distance minus obstacle radius."""
    best_t, best = float(log.t[0]), np.inf
    for t, obs in log.obstacles:
        if not obs:
            continue
        k = min(int(np.searchsorted(log.t, t)), len(log.t) - 1)
        centres = np.array([o["position"] for o in obs], float)
        radii = np.array([o["radius"] for o in obs], float)
        gap = float(np.min(np.linalg.norm(centres - log.position[k], axis=1) - radii))
        if gap < best:
            best_t, best = float(t), gap
    return best_t


def render_scene(mcap_path: str | Path, out_png: str | Path, at_s: float | None = None,
                 route: np.ndarray | None = None) -> Path:
    """Draw the scene at mission time at_s (default: closest_approach) into out_png."""
    from vosc_mission.plots import _pyplot, _sphere

    log = read_scene(mcap_path)
    t_at = closest_approach(log) if at_s is None else float(at_s)
    k = int(np.clip(np.searchsorted(log.t, t_at), 0, len(log.t) - 1))
    plt = _pyplot()
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    p = log.position
    ax.plot(*p[: k + 1].T, color="tab:blue", lw=2, label="flown")
    ax.plot(*p[k:].T, color="tab:blue", lw=1, alpha=0.3, ls="--", label="still to fly")
    if route is not None:
        ax.plot(*np.asarray(route).T, color="0.5", lw=0.8, ls=":", marker="o", ms=3,
                label="route")
    snaps = [(t, obs) for t, obs in log.obstacles if t <= log.t[k] + 1e-9]
    now = snaps[-1][1] if snaps else []
    tracks: dict[str, list] = {}
    for _, obs in snaps:
        for o in obs:
            tracks.setdefault(o["id"], []).append(o["position"])
    for pts in tracks.values():
        ax.plot(*np.array(pts).T, color="tab:red", lw=0.8, alpha=0.5)
    near = sorted(now, key=lambda o: np.linalg.norm(np.array(o["position"]) - p[k]) - o["radius"])
    for o in near[:MAX_SPHERES]:
        c, v = np.array(o["position"], float), np.array(o["velocity"], float)
        _sphere(ax, c, float(o["radius"]), "tab:red")
        if np.any(v):
            ax.quiver(*c, *(v * ARROW_S), color="darkred", lw=1.5)
    ax.scatter(*p[k], color="black", s=30, depthshade=False, label="vehicle")
    ax.quiver(*p[k], *(log.velocity[k] * ARROW_S), color="tab:blue", lw=2,
              label=f"velocity ({ARROW_S:g} s)")
    ax.quiver(*p[k], *(log.command[k] * ARROW_S), color="tab:green", lw=2, label="command")
    gap = min((np.linalg.norm(np.array(o["position"]) - p[k]) - o["radius"] for o in now),
              default=float("nan"))
    ax.set_title(f"{log.name}: t = {log.t[k]:.2f} s, planner mode {log.mode[k]}, "
                 f"nearest surface {gap:.2f} m")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    lo, hi = np.nanmin(p, axis=0), np.nanmax(p, axis=0)
    span = np.maximum(hi - lo, 1.0)
    ax.set_box_aspect(tuple(span / span.max()))
    ax.legend(loc="upper left", fontsize=8)
    out = Path(out_png)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out
