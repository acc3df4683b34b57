"""A run's 3D scene at one instant, drawn from its flight.mcap with matplotlib (a PNG; the
still that stands in for a Foxglove 3D panel). Units m, m/s, s; frame local ENU.

At the chosen instant (default: the closest approach, the smallest centre distance minus
obstacle radius over the obstacles logged): the path flown so far and the rest, each
obstacle as a sphere of its radius with its velocity arrow and its path so far, the
vehicle with its flown velocity and its command; from the scene channels (files that
have them: vosc_mission.viz.recorder) also the global B-spline, the local trajectory
flown at that instant, each obstacle's inflated radius R~ and the collision cones of the
threatening obstacles, as the live view shows them. Reads only the `mcap` file; one cut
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
    global_path: np.ndarray | None = None  # (G, 3) m, the last global B-spline drawn
    local_paths: tuple[tuple[float, np.ndarray | None], ...] = ()  # (t, (L, 3) m or None)
    cones: tuple[tuple[float, list[dict]], ...] = ()  # (t, /planner/cones' cones)
    inflated: tuple[tuple[float, dict[str, float]], ...] = ()  # (t, {id: R~ m})


def read_scene(path: str | Path) -> SceneLog:
    """The vehicle and obstacle channels of a flight.mcap. Raises RunLogError."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    rows: dict[str, list] = {topic: [] for topic in _TOPICS}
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


_TOPICS = ("/vehicle/state", "/command", "/planner/decision", "/obstacles", "/scene",
           "/scene/global", "/scene/local", "/planner/cones")
_STAMPED = ("/vehicle/state", "/scene", "/scene/global", "/scene/local")  # log time kept


def _keep(rows: dict[str, list], topic: str, log_time: int, data: bytes) -> None:
    msg = json.loads(data)
    if topic in _STAMPED:
        msg["_log_ns"] = log_time
    rows[topic].append(msg)


def _collect(reader, rows: dict[str, list]) -> None:
    for _, ch, msg in reader.iter_messages(topics=list(rows)):
        _keep(rows, ch.topic, msg.log_time, msg.data)


def _stream(fh, rows: dict[str, list]) -> None:
    """Messages record by record (StreamReader), for a file without its summary."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    for rec in StreamReader(fh, skip_magic=False).records:
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message) and topics.get(rec.channel_id) in rows:
            _keep(rows, topics[rec.channel_id], rec.log_time, rec.data)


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
        name=str(name), **_scene_channels(rows, states[:n]),
    )


def _scene_channels(rows: dict[str, list], states: list[dict]) -> dict:
    """The scene channels' paths, cones and R~ on mission time (their log times mapped
    through the vehicle states' log time -> t)."""
    ns = np.array([s["_log_ns"] for s in states], float)
    ts = np.array([s["t"] for s in states], float)

    def mission_t(msg: dict) -> float:
        return float(np.interp(msg["_log_ns"], ns, ts))

    def line(update: dict, name: str) -> np.ndarray | None:
        for e in update["entities"]:
            if e["id"] == name and e["lines"]:
                return np.array([[p["x"], p["y"], p["z"]] for p in e["lines"][0]["points"]])
        return None

    glob = [line(u, "global") for u in rows["/scene/global"]]
    inflated = tuple(
        (mission_t(u), {e["id"].split("/", 1)[1]: e["spheres"][1]["size"]["x"] / 2
                        for e in u["entities"] if e["id"].startswith("obstacle/")})
        for u in rows["/scene"])
    return {"global_path": glob[-1] if glob else None,
            "local_paths": tuple((mission_t(u), line(u, "local")) for u in rows["/scene/local"]),
            "cones": tuple((c["t"], c["cones"]) for c in rows["/planner/cones"]
                           if c.get("t") is not None),
            "inflated": inflated}


def _at(series: tuple, t: float):
    """The last (t_k, value) of `series` with t_k <= t (+ 1 us), or None."""
    last = None
    for tk, value in series:
        if tk > t + 1e-6:
            break
        last = value
    return last


def _cone(ax, apex: np.ndarray, axis: np.ndarray, half_angle: float, length: float,
          color: str) -> None:
    """A collision cone as 8 generator lines and the circle where it touches R~."""
    a = np.asarray(axis, float)
    e1 = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi = np.linspace(0.0, 2 * np.pi, 33)
    rim = (apex + a * length)[None] + length * np.tan(half_angle) * (
        np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    ax.plot(*rim.T, color=color, lw=0.9, alpha=0.8)
    for q in rim[:-1:4]:
        ax.plot(*np.array([apex, q]).T, color=color, lw=0.7, alpha=0.6)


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
                 route: np.ndarray | None = None, zoom_m: float | None = None) -> Path:
    """Draw the scene at mission time at_s (default: closest_approach) into out_png;
    `zoom_m`: only the cube of that half-width (m) about the vehicle (default: the run)."""
    from vosc_mission.plots import _pyplot, _sphere

    log = read_scene(mcap_path)
    t_at = closest_approach(log) if at_s is None else float(at_s)
    k = int(np.clip(np.searchsorted(log.t, t_at), 0, len(log.t) - 1))
    plt = _pyplot()
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    p = log.position
    crop = _cropper(p[k], zoom_m)
    ax.plot(*crop(p[: k + 1]).T, color="tab:blue", lw=2, label="flown")
    ax.plot(*crop(p[k:]).T, color="tab:blue", lw=1, alpha=0.3, ls="--", label="still to fly")
    if route is not None:
        ax.plot(*crop(np.asarray(route, float)).T, color="0.5", lw=0.8, ls=":", marker="o", ms=3,
                label="route")
    snaps = [(t, obs) for t, obs in log.obstacles if t <= log.t[k] + 1e-9]
    now = snaps[-1][1] if snaps else []
    tracks: dict[str, list] = {}
    for _, obs in snaps:
        for o in obs:
            tracks.setdefault(o["id"], []).append(o["position"])
    for pts in tracks.values():
        ax.plot(*crop(np.array(pts, float)).T, color="tab:red", lw=0.8, alpha=0.5)
    near = sorted(now, key=lambda o: np.linalg.norm(np.array(o["position"]) - p[k]) - o["radius"])
    big = _at(log.inflated, float(log.t[k])) or {}
    shells = 0
    for o in near[:MAX_SPHERES]:
        c, v = np.array(o["position"], float), np.array(o["velocity"], float)
        if zoom_m is not None and np.max(np.abs(c - p[k])) > zoom_m + float(o["radius"]):
            continue  # out of the zoomed cube
        _sphere(ax, c, float(o["radius"]), "tab:red")
        if o["id"] in big:
            _shell(ax, c, big[o["id"]])
            shells += 1
        if np.any(v):
            ax.quiver(*c, *(v * ARROW_S), color="darkred", lw=1.5)
    if shells:
        ax.plot([], [], color="tab:red", lw=0.6, ls=":", label="inflated radius R~")
    _paths_and_cones(ax, log, float(log.t[k]), crop)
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
    if zoom_m is not None:
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), p[k], strict=True):
            setter(c - zoom_m, c + zoom_m)
        ax.set_box_aspect((1.0, 1.0, 1.0))
    else:
        lo, hi = np.nanmin(p, axis=0), np.nanmax(p, axis=0)
        span = np.maximum(hi - lo, 1.0)
        ax.set_box_aspect(tuple(span / span.max()))
    ax.legend(loc="upper left", fontsize=8)
    out = Path(out_png)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def _shell(ax, centre: np.ndarray, radius: float) -> None:
    """The planner's inflated radius R~ about an obstacle: a faint dotted wireframe."""
    u, w = np.mgrid[0 : 2 * np.pi : 12j, 0 : np.pi : 7j]
    ax.plot_wireframe(centre[0] + radius * np.cos(u) * np.sin(w),
                      centre[1] + radius * np.sin(u) * np.sin(w), centre[2] + radius * np.cos(w),
                      color="tab:red", linewidth=0.4, alpha=0.35, linestyles=":")


def _cropper(centre: np.ndarray, half: float | None):
    """points (N, 3) -> the same with those outside the cube about centre set to NaN (line
    breaks: matplotlib's 3D axes do not clip), or unchanged without a zoom."""
    if half is None:
        return lambda pts: pts

    def crop(pts: np.ndarray) -> np.ndarray:
        out = np.array(pts, float)
        out[np.max(np.abs(out - centre), axis=1) > half] = np.nan
        return out

    return crop


def _paths_and_cones(ax, log: SceneLog, t: float, crop) -> None:
    """The global B-spline, the local trajectory and the cones at mission time t."""
    if log.global_path is not None:
        ax.plot(*crop(log.global_path).T, color="0.35", lw=1.0, label="global B-spline")
    local = _at(log.local_paths, t)
    if local is not None:
        ax.plot(*crop(local).T, color="tab:orange", lw=2.0, label="local trajectory")
    for i, c in enumerate(_at(log.cones, t) or []):
        _cone(ax, np.array(c["apex"]), np.array(c["axis"]), np.radians(c["half_angle_deg"]),
              float(c["length"]), "tab:orange")
        if i == 0:
            ax.plot([], [], color="tab:orange", lw=0.8, label="collision cone (threat)")
