"""How far PX4's position estimate wanders from SIH's truth, hovering and cruising.

    python -m tests.px4.estimate_error --instance 7 --out DIR
    python -m tests.px4.estimate_error --report DIR

The first form starts one PX4 SITL (SIH), takes off to 10 m, flies SCRIPT (hover, 5 m/s
north, hover, 4 m/s east, hover) with velocity setpoints, records PX4's estimate
(LOCAL_POSITION_NED through MAVSDK) and SIH's truth, writes DIR/velocity-*.csv and prints
the figures; the second reprints them from DIR. Figures: the estimate's position error
(estimate minus truth, aligned at the script's start) std dev per NED axis and its 1/e
correlation time, and the velocity error's std dev: what the mock's --position-sigma and
--estimate-drift model (vehicle/mock/estimate.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tests.px4 import stepfit
from tests.px4.step_response import _save, fly, fly_on_sitl

S = stepfit.Segment
SCRIPT = (S(20.0, (0.0, 0.0, 0.0)), S(12.0, (5.0, 0.0, 0.0)), S(10.0, (0.0, 0.0, 0.0)),
          S(10.0, (0.0, 4.0, 0.0)), S(10.0, (0.0, 0.0, 0.0)))
SETTLE_S = 2.0  # s after the script's start before the figures count (offboard entry)


def _one_over_e(x: np.ndarray, dt: float) -> float:
    """s: the lag at which the autocorrelation of x first falls below 1/e."""
    x = x - x.mean()
    ac = np.correlate(x, x, "full")[len(x) - 1:]
    below = np.nonzero(ac / ac[0] < np.exp(-1.0))[0]
    return float(below[0] * dt) if len(below) else float("inf")


def figures(out_dir: Path) -> dict:
    """The estimate's error figures from a recorded flight in out_dir."""
    tel = np.loadtxt(out_dir / "velocity-telemetry.csv", delimiter=",", skiprows=1)
    truth = np.loadtxt(out_dir / "velocity-truth.csv", delimiter=",", skiprows=1)
    t0 = json.loads((out_dir / "velocity-meta.json").read_text())["t0"]
    t = tel[:, 0]
    inside = (t > t0 + SETTLE_S) & (t < t0 + stepfit.script_duration(SCRIPT))
    t = t[inside]
    true_at = np.column_stack([np.interp(t, truth[:, 0], truth[:, k]) for k in range(1, 7)])
    err = tel[inside, 1:7] - true_at
    pos = err[:, :3] - err[0, :3]  # aligned once, as the mission judge aligns the truth
    dt = float(np.median(np.diff(t)))
    return {
        "samples": int(len(t)),
        "position_error_std_m": [round(float(x), 3) for x in pos.std(axis=0)],
        "position_error_p99_norm_m": round(float(np.percentile(np.linalg.norm(pos, axis=1),
                                                               99)), 3),
        "position_error_one_over_e_s": [round(_one_over_e(pos[:, k], dt), 2) for k in range(3)],
        "velocity_error_std_mps": [round(float(x), 3) for x in err[:, 3:].std(axis=0)],
    }


def record(instance: int, out_dir: Path) -> None:
    """Fly SCRIPT on a new PX4 SITL instance and save what it recorded in out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    _save(out_dir, *fly_on_sitl(instance, lambda url: fly(url, SCRIPT, "velocity")))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.px4.estimate_error", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--instance", type=int, default=7, help="PX4 SITL instance (own ports)")
    p.add_argument("--out", type=Path, help="directory for the recorded flight")
    p.add_argument("--report", type=Path, help="only print the figures of a recorded flight")
    args = p.parse_args(argv)
    if args.report is None and args.out is None:
        p.error("--out DIR or --report DIR")
    if args.report is None:
        record(args.instance, args.out)
    print(json.dumps(figures(args.report or args.out), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
