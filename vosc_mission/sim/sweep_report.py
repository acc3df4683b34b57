"""summary.md and the per-parameter plots of `vosc bench sweep`, from its stored rows.

Per parameter point (and family, planner): success rate with its Wilson 95 % interval,
contacts, min clearance (worst, 5th percentile, median; m), and over successful runs the
mean path length (m), flight time (s) and RMS jerk (m/s^3). matplotlib lazily, Agg.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
MAX_SERIES = 8  # lines per panel before the other parameters are pooled
RANDOM_BINS = 8  # bins of a randomly sampled parameter's range


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (low, high) of a proportion k/n; (nan, nan) when n == 0."""
    if n <= 0:
        return math.nan, math.nan
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _vals(rows: Sequence[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows if r.get(key) is not None], float)


def stats(rows: Sequence[dict]) -> dict:
    """Aggregates of one group of rows (see the module docstring)."""
    n = len(rows)
    ok = [r for r in rows if r.get("success") == 1]
    lo, hi = wilson(len(ok), n)
    clr = _vals(rows, "min_clearance_m")

    def pct(q: float) -> float:
        return float(np.percentile(clr, q)) if clr.size else math.nan

    def mean(key: str) -> float:
        v = _vals(ok, key)
        return float(v.mean()) if v.size else math.nan

    return {
        "n": n, "success": len(ok), "rate": len(ok) / n if n else math.nan, "lo": lo, "hi": hi,
        "contact": sum(r.get("contact") == 1 for r in rows),
        "error": sum(r.get("end_reason") == "error" for r in rows),
        "clr_min": float(clr.min()) if clr.size else math.nan, "clr_p5": pct(5),
        "clr_p50": pct(50), "path": mean("path_length_m"), "time": mean("flight_time_s"),
        "jerk": mean("jerk_rms"),
    }


def groups(rows: Sequence[dict], params: Sequence[str]) -> dict[tuple, list[dict]]:
    """Rows per (experiment, planner, *parameter values), in first-seen order."""
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["experiment"], r["planner"], *(r.get(p) for p in params))
        out.setdefault(key, []).append(r)
    return out


def _f(x: float, digits: int = 2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def summary(rows: Sequence[dict], params: Sequence[str], title: str = "Sweep") -> str:
    """The summary.md text: one table row per family, planner and parameter point."""
    head = ["family", "planner", *params, "runs", "success (95 % CI)", "contact",
            "clearance min / p5 / p50 m", "path m", "time s", "jerk m/s^3"]
    lines = [f"# {title}", "", f"{len(rows)} runs. Success = goal reached with no contact; "
             "the interval is Wilson's 95 % score interval; clearance over all runs, path, "
             "time and jerk means over successful runs.", "",
             "| " + " | ".join(head) + " |",
             "|---|---|" + "---:|" * (len(head) - 2)]
    for key, rs in sorted(groups(rows, params).items(), key=lambda kv: _sort_key(kv[0])):
        s = stats(rs)
        cells = [key[0], key[1], *(f"{x:g}" if x is not None else "-" for x in key[2:]),
                 str(s["n"]),
                 f"{100 * s['rate']:.1f} % [{100 * s['lo']:.1f}, {100 * s['hi']:.1f}]",
                 str(s["contact"]),
                 f"{_f(s['clr_min'])} / {_f(s['clr_p5'])} / {_f(s['clr_p50'])}",
                 _f(s["path"]), _f(s["time"]), _f(s["jerk"])]
        lines.append("| " + " | ".join(cells) + " |")
    errors = sum(r.get("end_reason") == "error" for r in rows)
    lines += ["", f"Runs that crashed (end_reason error): {errors}.", ""]
    return "\n".join(lines) + "\n"


def _sort_key(key: tuple) -> tuple:
    return (key[0], key[1], *(math.inf if x is None else x for x in key[2:]))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _series(rows: Sequence[dict], params: Sequence[str], name: str, mode: str
            ) -> dict[str, dict[float, list[dict]]]:
    """label -> x -> rows, for the plot against parameter `name`."""
    others = [p for p in params if p != name]
    xs = _vals(rows, name)
    edges = None
    if mode == "random" and xs.size:
        edges = np.linspace(xs.min(), xs.max(), RANDOM_BINS + 1)

    def x_of(r: dict) -> float:
        x = float(r[name])
        if edges is None:
            return x
        i = min(int(np.searchsorted(edges, x, side="right")) - 1, RANDOM_BINS - 1)
        return float(0.5 * (edges[i] + edges[i + 1]))

    def label(r: dict, pooled: bool) -> str:
        lab = f"{r['experiment']} {r['planner']}"
        if not pooled:
            lab += "".join(f", {p}={r.get(p):g}" for p in others)
        return lab

    pooled = mode == "random" or len({label(r, False) for r in rows}) > MAX_SERIES
    out: dict[str, dict[float, list[dict]]] = {}
    for r in rows:
        if r.get(name) is None:
            continue
        out.setdefault(label(r, pooled), {}).setdefault(x_of(r), []).append(r)
    return out


def plots(rows: Sequence[dict], params: Sequence[str], out_dir: Path, mode: str
          ) -> list[Path]:
    """out_dir/sweep_<param>.png per swept parameter: success rate (Wilson 95 % bars) and
    clearance (5th percentile and median) against the parameter."""
    plt = _pyplot()
    written = []
    for name in params:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
        series = sorted(_series(rows, params, name, mode).items())
        span = np.ptp(_vals(rows, name)) if rows else 0.0
        for i, (label, by_x) in enumerate(series):
            xs = sorted(by_x)
            st = [stats(by_x[x]) for x in xs]
            rate = np.array([100 * s["rate"] for s in st])
            err = np.clip([[100 * (s["rate"] - s["lo"]) for s in st],
                           [100 * (s["hi"] - s["rate"]) for s in st]], 0.0, None)
            shift = (i - (len(series) - 1) / 2) * 0.008 * span  # bars side by side
            line = a1.errorbar(np.array(xs) + shift, rate, yerr=err, marker="o", capsize=3,
                               label=label)
            colour = line[0].get_color()
            a2.plot(xs, [s["clr_p50"] for s in st], marker="o", color=colour, label=label)
            a2.plot(xs, [s["clr_p5"] for s in st], marker="v", linestyle="--", color=colour)
        n = len(rows)
        a1.set_title(f"success rate (%), Wilson 95 % interval ({n} runs)", fontsize=9)
        a2.set_title("min clearance (m): median (solid), 5th percentile (dashed)", fontsize=9)
        a2.axhline(0.0, color="red", linewidth=0.8)
        for ax in (a1, a2):
            ax.set_xlabel(name + (" (binned)" if mode == "random" else ""))
            ax.grid(alpha=0.3)
        a1.legend(fontsize=7)
        fig.tight_layout()
        path = out_dir / f"sweep_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
