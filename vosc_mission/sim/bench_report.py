"""table.md and PNG plots of `vosc bench paper`, from its result rows and run directories.

Units: m, s, m/s^3 (jerk RMS), ms (decision time). matplotlib is imported lazily (Agg).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vosc_mission.mission import Mission
from vosc_mission.sim.bench import (
    DENSE,
    EXP1,
    EXP2,
    EXP3,
    FAST,
    FAST_FACTOR,
    GEOFENCE_TOLERANCE_M,
    NOISE_M,
    NOISY,
    Plan,
    summarize_groups,
)

FAMILY_TITLES = {
    EXP1: "Experiment 1: one dynamic + three static obstacles (paper Sec. IV-A)",
    EXP2: "Experiment 2: two dynamic obstacles (paper Sec. IV-B; Table 2 reconstructed)",
    EXP3: "Experiment 3: 10x10x3 m room, moving obstacles r = 0.4 m (paper Table 3)",
    DENSE: "Beyond the paper: dense room (16 and 32 obstacles)",
    NOISY: f"Beyond the paper: noisy tracks ({NOISE_M} m per axis, matching covariance)",
    FAST: f"Beyond the paper: obstacles {FAST_FACTOR[0]}-{FAST_FACTOR[1]} x faster than the vehicle",
}
METRICS = (
    ("success rate", "success"),
    ("path length (m, mean of successful runs)", "path_length_m"),
    ("flight time (s, mean of successful runs)", "flight_time_s"),
    ("smoothness: RMS jerk (m/s^3, mean of successful runs)", "jerk_rms"),
    ("minimum speed while avoiding (m/s, slowest successful run, from the first time at "
     "90 % of cruise on)", "min_avoid_speed"),
    ("energy proxy: integral of |a|^2 (m^2/s^3, mean of successful runs)", "accel_energy"),
    ("minimum clearance (m, worst run / mean)", "min_clearance"),
    ("decision time (ms, median over runs of each run p50 / p99)", "plan_ms"),
)


def _f(x: float, digits: int = 2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _cell(g: dict | None, metric: str) -> str:
    if g is None:
        return "-"
    if metric == "success":
        return f"{100.0 * g['success'] / g['n']:.0f} % ({g['success']}/{g['n']})"
    if metric == "min_clearance":
        return f"{_f(g['min_clearance_worst'])} / {_f(g['min_clearance_mean'])}"
    if metric == "plan_ms":
        return f"{_f(g['plan_ms_p50'], 3)} / {_f(g['plan_ms_p99'], 3)}"
    return _f(g[metric])


def _planner_order(rows: Sequence[dict], planners: Sequence[str]) -> list[str]:
    present = {r["planner"] for r in rows}
    return [p for p in planners if p in present]


def _scripted_table(exp: str, groups: dict, planners: Sequence[str]) -> list[str]:
    keys = [k for k in groups if k[0] == exp]
    if not keys:
        return []
    lines = [f"## {FAMILY_TITLES[exp]}", "",
             "| planner | success | path length m | flight time s | RMS jerk m/s^3 | "
             "min speed avoiding m/s | energy proxy m^2/s^3 | "
             "min clearance m | decision p50 ms | decision p99 ms |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    by_planner = {k[1]: groups[k] for k in keys}
    for p in planners:
        g = by_planner.get(p)
        if g is None:
            continue
        ok = "yes" if g["success"] == g["n"] else (
            "contact" if g["contact"] else ("error" if g["error"] else "no (time-out)"))
        lines.append(
            f"| {p} | {ok} | {_f(g['path_length_m'])} | {_f(g['flight_time_s'])} | "
            f"{_f(g['jerk_rms'])} | {_f(g['min_avoid_speed'])} | {_f(g['accel_energy'], 0)} | "
            f"{_f(g['min_clearance_worst'])} | "
            f"{_f(g['plan_ms_p50'], 3)} | {_f(g['plan_ms_p99'], 3)} |"
        )
    ours = by_planner.get("vosc")
    if ours is not None and ours["success"] and math.isfinite(ours["path_length_m"]):
        rel = []
        for p in planners:
            g = by_planner.get(p)
            if p == "vosc" or g is None or not g["success"]:
                continue
            dl = 100.0 * (1.0 - ours["path_length_m"] / g["path_length_m"])
            dt = 100.0 * (1.0 - ours["flight_time_s"] / g["flight_time_s"])
            rel.append(f"{abs(dl):.2f} % {'shorter' if dl >= 0 else 'longer'} and "
                       f"{abs(dt):.2f} % {'faster' if dt >= 0 else 'slower'} than {p}")
        if rel:
            lines += ["", "vosc path: " + "; ".join(rel) + "."]
    return lines + [""]


ROOM_FAMILIES = (EXP3, DENSE, NOISY)  # the paper's room and its harder variants
SIDE_METRICS = (("path length m", "path_length_m"), ("flight time s", "flight_time_s"),
                ("RMS jerk m/s^3", "jerk_rms"),
                ("min speed while avoiding m/s", "min_avoid_speed_mps"),
                ("energy proxy m^2/s^3", "accel_energy"))


def _paired(rows: Sequence[dict], exps: Sequence[str], a: str, b: str
            ) -> list[tuple[dict, dict]]:
    """(row of a, row of b) for every scenario of `exps` that both planners flew to the
    goal without contact."""
    def key(r: dict) -> tuple:
        return r["experiment"], str(r["obstacles"]), str(r["seed"])

    ok_b = {key(r): r for r in rows
            if r["planner"] == b and r["experiment"] in exps and str(r["success"]) == "1"}
    return [(r, ok_b[key(r)]) for r in rows
            if r["planner"] == a and r["experiment"] in exps and str(r["success"]) == "1"
            and key(r) in ok_b]


def _pair_mean(pairs: Sequence[tuple[dict, dict]], col: str) -> tuple[float, float]:
    vals = [(float(x[col]), float(y[col])) for x, y in pairs
            if str(x.get(col, "")) != "" and str(y.get(col, "")) != ""]
    if not vals:
        return math.nan, math.nan
    arr = np.array(vals)
    return float(arr[:, 0].mean()), float(arr[:, 1].mean())


def _successes(rows: Sequence[dict], exps: Sequence[str], planner: str) -> str:
    rs = [r for r in rows if r["planner"] == planner and r["experiment"] in exps]
    return f"{sum(str(r['success']) == '1' for r in rs)}/{len(rs)}"


def _side_by_side(rows: Sequence[dict], planners: Sequence[str]) -> list[str]:
    """VOSC and DWA on the same scenarios: experiment 1, the mean of the room families
    over the scenarios both flew successfully, and the success counts."""
    if "vosc" not in planners or "dwa" not in planners:
        return []
    lines = ["## VOSC and DWA side by side", "",
             "Experiment 1, and the room families (exp. 3, dense, noisy) as the mean over the "
             "scenarios both planners flew to the goal without contact (for the minimum speed "
             "while avoiding: the mean of each run's minimum). Minimum speed while avoiding: "
             "the slowest sample in mode avoid, brake or escape, from the first time the "
             "vehicle reached 90 % of its cruise speed on. Energy proxy: the integral of "
             "the squared acceleration over the flight.", "",
             "| | vosc | dwa | vosc / dwa |", "|---|---:|---:|---:|"]

    def line(label: str, x: float, y: float) -> None:
        ratio = x / y if math.isfinite(x) and math.isfinite(y) and y != 0.0 else math.nan
        lines.append(f"| {label} | {_f(x)} | {_f(y)} | {_f(ratio)} |")

    for title, exps in (("experiment 1", (EXP1,)), ("room families", ROOM_FAMILIES)):
        if not any(r["experiment"] in exps for r in rows):
            continue
        pairs = _paired(rows, exps, "vosc", "dwa")
        for label, col in SIDE_METRICS:
            x, y = _pair_mean(pairs, col)
            line(f"{title}: {label}", x, y)
        if title == "room families":
            lines.append(f"| {title}: scenarios flown by both | {len(pairs)} | {len(pairs)} | |")
    for title, exps in (("room families: success", ROOM_FAMILIES), ("obstacles faster than "
                        "the vehicle: success", (FAST,))):
        if not any(r["experiment"] in exps for r in rows):
            continue
        lines.append(f"| {title} | {_successes(rows, exps, 'vosc')} | "
                     f"{_successes(rows, exps, 'dwa')} | |")
    return lines + [""]


def _family_tables(exp: str, groups: dict, planners: Sequence[str]) -> list[str]:
    keys = [k for k in groups if k[0] == exp]
    if not keys:
        return []
    counts = sorted({k[2] for k in keys})
    lines = [f"## {FAMILY_TITLES[exp]}", ""]
    for title, metric in METRICS:
        lines += [f"{title}:", "",
                  "| planner | " + " | ".join(f"{c} obstacles" for c in counts) + " |",
                  "|---|" + "---:|" * len(counts)]
        for p in planners:
            if not any(k[1] == p for k in keys):
                continue
            cells = [_cell(groups.get((exp, p, c)), metric) for c in counts]
            lines.append(f"| {p} | " + " | ".join(cells) + " |")
        lines.append("")
    out = []
    for p in planners:
        gs = [g for k, g in groups.items() if k[0] == exp and k[1] == p]
        if gs:
            out.append(f"{p} {sum(g['geofence_out'] for g in gs)}/{sum(g['n'] for g in gs)}")
    lines += [f"Runs that left the room by more than {GEOFENCE_TOLERANCE_M} m (geofence; no "
              "planner is told about it, success does not count it): " + ", ".join(out) + ".",
              ""]
    return lines


def _failures(rows: Sequence[dict]) -> list[str]:
    bad = [r for r in rows if str(r["success"]) != "1"]
    lines = ["## Failed runs", ""]
    if not bad:
        return lines + ["None: every run reached the goal without contact.", ""]
    lines += ["| experiment | planner | obstacles | seed | reason | min clearance m | run |",
              "|---|---|---:|---:|---|---:|---|"]
    for r in bad:
        if r.get("end_reason") == "error":
            reason = f"error: {r.get('error', '')}"
        elif str(r["contact"]) == "1":
            reason = f"contact at t = {r.get('contact_t_s') or '?'} s"
            if str(r.get("reached_goal")) == "1":
                reason += " (goal reached afterwards)"
        else:
            reason = (f"{r.get('end_reason') or 'time-out'}, "
                      f"{r.get('final_distance_m') or '?'} m from goal")
        lines.append(f"| {r['experiment']} | {r['planner']} | {r['obstacles']} | {r['seed']} | "
                     f"{reason} | {r['min_clearance_m'] or '-'} | {r['run_dir']} |")
    counts: dict[str, list[int]] = {}
    for r in rows:
        c = counts.setdefault(r["planner"], [0, 0])
        c[0] += str(r["success"]) != "1"
        c[1] += 1
    lines += ["", "Failures per planner: " + ", ".join(
        f"{p} {f}/{n}" for p, (f, n) in counts.items()) + "."]
    return lines + [""]


def tables(rows: Sequence[dict], planners: Sequence[str], plan: Plan) -> str:
    """The whole table.md."""
    import os
    import platform

    planners = _planner_order(rows, planners)
    groups = summarize_groups(rows)
    lines = [
        "# VOSC benchmark", "",
        f"Regenerate: `vosc bench paper --out DIR --seeds {plan.seeds}"
        f"{' --quick' if plan.exp3_counts != Plan().exp3_counts else ''}"
        f"{' --families ' + ','.join(plan.families) if plan.families else ''}"
        f" --planners {','.join(planners)}` (Python {platform.python_version()}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs).", "",
        f"{len(rows)} runs, planners {', '.join(planners)}, seeds 0..{plan.seeds - 1} for the "
        "random families. Lock-step simulation at 50 Hz, point-mass plant with the mission's "
        "acceleration limit, the same sensing range, limits and plant for every planner. "
        "Success = goal reached with no contact (clearance = centre distance minus both radii, "
        "judged between samples too). Decision time is wall clock of one plan() call inside "
        "the run (machine shared, see `vosc bench latency` for the controlled measurement).",
        "",
    ]
    lines += _side_by_side(rows, planners)
    for exp in (EXP1, EXP2):
        lines += _scripted_table(exp, groups, planners)
    for exp in (EXP3, DENSE, NOISY, FAST):
        lines += _family_tables(exp, groups, planners)
    lines += _failures(rows)
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- plots


def plots(rows: Sequence[dict], out_dir: Path, planners: Sequence[str],
          missions: dict[str, Mission]) -> list[Path]:
    """Figs 10/13 (3D paths), Fig 11 (velocity around the avoidance), Table 3 metrics."""
    from vosc_mission.plots import read_modes

    planners = _planner_order(rows, planners)
    written: list[Path] = []
    for exp, fig, vfig in ((EXP1, "fig10_exp1_trajectories.png", "fig11_exp1_velocity.png"),
                           (EXP2, "fig13_exp2_trajectories.png", "fig11_exp2_velocity.png")):
        runs = _scripted_runs(rows, out_dir, exp, planners)
        if not runs:
            continue
        written.append(_plot_3d(runs, out_dir / fig, exp, missions[exp]))
        written.append(_plot_velocities(
            [(p, d, read_modes(d / "trajectory.csv")) for p, d in runs],
            out_dir / vfig, FAMILY_TITLES[exp]))
    groups = summarize_groups(rows)
    for exp, name in ((EXP3, "table3_exp3_metrics.png"), (DENSE, "dense_metrics.png"),
                      (NOISY, "noisy_metrics.png"), (FAST, "fast_metrics.png")):
        if any(k[0] == exp for k in groups):
            written.append(_plot_family(groups, exp, planners, out_dir / name))
    return written


def _scripted_runs(rows, out_dir: Path, exp: str, planners) -> list[tuple[str, Path]]:
    out = []
    for p in planners:
        for r in rows:
            d = out_dir / r["run_dir"]
            if r["experiment"] == exp and r["planner"] == p and (d / "trajectory.csv").is_file():
                out.append((p, d))
                break
    return out


def _plot_3d(runs, path: Path, exp: str, mission: Mission) -> Path:
    from vosc_mission.plots import plot_trajectories_3d
    from vosc_mission.sim.metrics import read_obstacles, read_trajectory

    trajs = []
    for p, d in runs:
        trajs.append((p, read_trajectory(d / "trajectory.csv")))
    # the vosc run first: closest-approach spheres are drawn against the first run
    trajs.sort(key=lambda x: x[0] != "vosc")
    obs_dir = next(d for p, d in runs if p == trajs[0][0])
    obstacles = read_obstacles(obs_dir / "obstacles.csv")
    return plot_trajectories_3d(trajs, obstacles, path, title=FAMILY_TITLES[exp],
                                route=mission.route)


def _avoid_window(t: np.ndarray, modes: np.ndarray | None) -> tuple[float, float]:
    if modes is None or len(modes) != len(t):
        return float(t[0]), float(t[-1])
    active = np.flatnonzero((modes != "track") & (modes != "done"))
    if active.size == 0:
        return float(t[0]), float(t[-1])
    return max(float(t[0]), float(t[active[0]]) - 1.0), min(float(t[-1]),
                                                             float(t[active[-1]]) + 2.0)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _plot_velocities(runs, path: Path, title: str) -> Path:
    """One panel per planner: vx, vy, vz, |v| over the avoidance window (+1 s / +2 s)."""
    from vosc_mission.sim.metrics import read_trajectory

    plt = _pyplot()
    fig, axes = plt.subplots(len(runs), 1, figsize=(9, 2.4 * len(runs)), squeeze=False)
    for ax, (p, d, modes) in zip(axes[:, 0], runs, strict=True):
        tr = read_trajectory(d / "trajectory.csv")
        lo, hi = _avoid_window(tr.t, modes)
        sel = (tr.t >= lo) & (tr.t <= hi)
        for i, lab in enumerate(("vx east", "vy north", "vz up")):
            ax.plot(tr.t[sel], tr.velocity[sel, i], label=lab, linewidth=1.2)
        ax.plot(tr.t[sel], np.linalg.norm(tr.velocity[sel], axis=1), "k--", linewidth=1.0,
                label="|v|")
        if modes is not None and len(modes) == len(tr.t):
            act = (modes[sel] != "track") & (modes[sel] != "done")
            if act.any():
                ax.fill_between(tr.t[sel], 0, 1, where=act, transform=ax.get_xaxis_transform(),
                                color="tab:orange", alpha=0.15, label="avoiding")
        ax.set_ylabel(f"{p}\nm/s")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(title, fontsize=9)
    axes[0, 0].legend(fontsize=7, ncol=5, loc="lower right")
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_family(groups: dict, exp: str, planners, path: Path) -> Path:
    """Success rate, path length, flight time, jerk, worst clearance, decision p50 vs count."""
    plt = _pyplot()
    panels = (("success rate (%)", lambda g: 100.0 * g["success"] / g["n"]),
              ("path length (m)", lambda g: g["path_length_m"]),
              ("flight time (s)", lambda g: g["flight_time_s"]),
              ("RMS jerk (m/s^3)", lambda g: g["jerk_rms"]),
              ("worst min clearance (m)", lambda g: g["min_clearance_worst"]),
              ("decision p50 (ms)", lambda g: g["plan_ms_p50"]))
    counts = sorted({k[2] for k in groups if k[0] == exp})
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, (label, fn) in zip(axes.ravel(), panels, strict=True):
        for p in planners:
            ys = [fn(groups[(exp, p, c)]) if (exp, p, c) in groups else math.nan
                  for c in counts]
            ax.plot(counts, ys, marker="o", label=p)
        ax.set_xlabel("obstacles")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
        if label.startswith("worst"):
            ax.axhline(0.0, color="red", linewidth=0.8)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(FAMILY_TITLES[exp], fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(rows: Sequence[dict], out_dir: Path, planners: Sequence[str], plan: Plan,
                 missions: dict[str, Mission]) -> None:
    """table.md and the PNG plots of a finished benchmark (`sim.bench.run_paper`) in out_dir."""
    (out_dir / "table.md").write_text(tables(rows, planners, plan))
    plots(rows, out_dir, planners, missions)
