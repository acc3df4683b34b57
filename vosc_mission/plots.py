"""Plots of runs from trajectory.csv + obstacles.csv (simulator, bench, flight logs).

matplotlib is imported inside the functions with the Agg backend (files only, no display),
so importing this module has no side effect. Units m, s, m/s; frame ENU.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vosc_mission.sim.metrics import (
    ObstacleLog,
    RunLogError,
    TrajectoryLog,
    read_obstacles,
    read_trajectory,
)

MAX_SPHERES = 24  # closest-approach spheres drawn (the nearest obstacles first)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _max_n_locator(n: int):
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(n)


def find_run_files(run_dir: str | Path) -> tuple[Path, Path | None]:
    """(trajectory.csv, obstacles.csv or None) of a run directory.

    Accepts the simulator's layout (DIR/trajectory.csv, DIR/obstacles.csv) and the flight
    log's, where DIR/vehicle/ holds the mock vehicle's ground truth: that one is preferred
    (DIR/trajectory.csv is then what the service saw). obstacles.csv is taken from the
    trajectory's directory, else from the other one.
    """
    run_dir = Path(run_dir)
    places = [run_dir / "vehicle", run_dir]
    traj = next((d / "trajectory.csv" for d in places if (d / "trajectory.csv").is_file()), None)
    if traj is None:
        raise RunLogError(f"{run_dir}: no trajectory.csv here nor in {run_dir / 'vehicle'}")
    places.sort(key=lambda d: d != traj.parent)
    obs = next((d / "obstacles.csv" for d in places if (d / "obstacles.csv").is_file()), None)
    return traj, obs


def read_modes(trajectory_csv: str | Path) -> np.ndarray | None:
    """The `mode` column of trajectory.csv as strings, or None if there is none."""
    log = read_mode_log(trajectory_csv)
    return None if log is None else log[1]


def read_mode_log(trajectory_csv: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, mode) columns of a trajectory.csv with a `mode` column, or None without one."""
    path = Path(trajectory_csv)
    with path.open() as fh:
        header = [c.strip() for c in fh.readline().strip().split(",")]
    if "mode" not in header or header[0] != "t":
        return None
    col = header.index("mode")
    raw = np.loadtxt(path, delimiter=",", skiprows=1, usecols=[0, col], dtype=str, ndmin=2,
                     quotechar='"')
    try:
        return raw[:, 0].astype(float), raw[:, 1]
    except ValueError as exc:
        raise RunLogError(f"{path}: unreadable time stamps ({exc})") from None


def modes_at(t: np.ndarray, modes: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
    """The planner mode in force at each time t (latest logged mode at or before t)."""
    if modes is None or len(modes[0]) == 0:
        return None
    mt, mode = modes
    idx = np.clip(np.searchsorted(mt, t, side="right") - 1, 0, len(mt) - 1)
    return mode[idx]


def _sphere(ax, centre: np.ndarray, radius: float, color: str) -> None:
    u, w = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 9j]
    ax.plot_wireframe(
        centre[0] + radius * np.cos(u) * np.sin(w),
        centre[1] + radius * np.sin(u) * np.sin(w),
        centre[2] + radius * np.cos(w),
        color=color, linewidth=0.4, alpha=0.6,
    )


def plot_trajectories_3d(
    runs: Sequence[tuple[str, TrajectoryLog]],
    obstacles: ObstacleLog | None,
    path: str | Path,
    title: str = "",
    route: np.ndarray | None = None,
) -> Path:
    """3D paths of one or more runs (label, trajectory), the obstacles' paths, and a sphere
    for each obstacle at its closest approach to the first run. Writes a PNG at `path`."""
    plt = _pyplot()
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    points = []
    for label, traj in runs:
        ax.plot(*traj.position.T, linewidth=1.6, label=label)
        points.append(traj.position)
    first = runs[0][1]
    ax.scatter(*first.position[0], color="green", marker="o", s=30, label="start")
    if route is not None:
        route = np.asarray(route, float)
        ax.plot(*route.T, color="grey", linestyle=":", linewidth=0.8, label="route")
        ax.scatter(*route[-1], color="red", marker="*", s=80, label="goal")
        points.append(route)
    if obstacles is not None and len(obstacles.ids):
        obs_pos, valid = obstacles.on_grid(first.t)
        dist = np.linalg.norm(obs_pos - first.position[:, None, :], axis=-1)
        dist = np.where(valid, dist, np.inf)
        closest = np.argmin(dist, axis=0)
        gap = dist[closest, np.arange(len(obstacles.ids))] - obstacles.radius
        for j in np.argsort(gap)[:MAX_SPHERES]:
            if not np.isfinite(gap[j]):
                continue
            own = obstacles.index == j
            ax.plot(*obstacles.position[own].T, color="black", linestyle="--", linewidth=0.7)
            _sphere(ax, obs_pos[closest[j], j], float(obstacles.radius[j]), "tab:red")
            ax.scatter(*first.position[closest[j]], color="tab:red", marker="x", s=20)
        for j in np.argsort(gap)[MAX_SPHERES:]:
            own = obstacles.index == j
            ax.plot(*obstacles.position[own].T, color="black", linestyle="--", linewidth=0.5)
        points.append(obstacles.position)
    allp = np.vstack(points)
    span = allp.max(axis=0) - allp.min(axis=0)
    span = np.maximum(span, max(0.1 * span.max(), 1e-3))
    ax.set_box_aspect(tuple(span / span.max()))
    for axis, extent in zip((ax.xaxis, ax.yaxis, ax.zaxis), span / span.max(), strict=True):
        if extent < 0.3:  # a flat axis: few ticks, or their labels overlap
            axis.set_major_locator(_max_n_locator(3))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(title or "trajectory (ENU)")
    ax.legend(loc="upper left", fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_velocity(
    traj: TrajectoryLog,
    path: str | Path,
    title: str = "",
    modes: np.ndarray | None = None,
) -> Path:
    """Velocity components and speed (m/s) over time; avoidance steps (planner mode other
    than "track" or "done") shaded."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, name in enumerate(("vx east", "vy north", "vz up")):
        ax.plot(traj.t, traj.velocity[:, i], label=name, linewidth=1.2)
    ax.plot(traj.t, np.linalg.norm(traj.velocity, axis=1), label="|v|", color="black",
            linewidth=1.0, linestyle="--")
    if modes is not None and len(modes) == len(traj.t):
        active = (np.asarray(modes) != "track") & (np.asarray(modes) != "done")
        if active.any():
            ax.fill_between(traj.t, 0, 1, where=active, transform=ax.get_xaxis_transform(),
                            color="tab:orange", alpha=0.15, label="avoiding")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("velocity (m/s)")
    ax.set_title(title or "velocity (ENU)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=5)
    path = Path(path)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_run(run_dir: str | Path, route: np.ndarray | None = None) -> list[Path]:
    """Write DIR/trajectory_3d.png and DIR/velocity.png for a run directory."""
    run_dir = Path(run_dir)
    traj_csv, obs_csv = find_run_files(run_dir)
    traj = read_trajectory(traj_csv)
    obstacles = read_obstacles(obs_csv) if obs_csv is not None else None
    name = run_dir.resolve().name
    modes = read_mode_log(traj_csv)
    if modes is None and traj_csv.parent != run_dir and (run_dir / "trajectory.csv").is_file():
        modes = read_mode_log(run_dir / "trajectory.csv")  # the service's decisions
    return [
        plot_trajectories_3d([("vehicle", traj)], obstacles, run_dir / "trajectory_3d.png",
                             title=name, route=route),
        plot_velocity(traj, run_dir / "velocity.png", title=name,
                      modes=modes_at(traj.t, modes)),
    ]
