"""Fit the mock's `px4` plant (vehicle/mock/response.py) to a PX4 SITL step-response record.

    python -m tests.px4.fit_plant DIR      # DIR from `python -m tests.px4.step_response`
    python -m tests.px4.fit_plant --replay DIR   # the mock's plants on the same setpoints

Simulates the response model on the commanded velocity of the velocity-only flight and
least-squares its parameters per axis group (horizontal: north and east together;
vertical) against SIH's true velocity. Prints the fitted AxisResponse figures (pasted
into response.py and docs/px4-response.md) and the RMS velocity residual (m/s). With
--replay, feeds the recorded setpoints of both flights (velocity-only and position +
velocity) into the mock's flight model (pure, simulated time) with the `px4` and the
`ideal` plant and prints the same step tables as step_response for them.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from tests.px4 import stepfit
from tests.px4.step_response import _load, markdown
from vosc_mission.vehicle.mock import flight, px4, response

DT = 0.01  # s, simulation step
NAMES = ("dead_time", "kp", "ki", "drag", "actuator_lag", "integral_max")


def simulate(resp: response.Px4Response, cmd: np.ndarray, v0: np.ndarray,
             t: np.ndarray) -> np.ndarray:
    """Velocity (len(t), 3) the model flies from v0 under cmd ((N, 4) time, NED m/s)."""
    grid = np.arange(t[0], t[-1] + DT, DT)
    idx = np.clip(np.searchsorted(cmd[:, 0], grid, side="right") - 1, 0, None)
    p, v, out = np.zeros(3), np.asarray(v0, float).copy(), np.empty((len(grid), 3))
    for i, k in enumerate(idx):
        p, v, _ = resp(p, v, cmd[k, 1:], DT)
        out[i] = v
    return np.column_stack([np.interp(t, grid, out[:, a]) for a in range(3)])


def fit(rec, axes: list[int], start: response.AxisResponse, vertical: bool) -> tuple:
    """Least-squares AxisResponse for `axes` of a record; returns (fit, rms m/s)."""
    t = rec.flown[:, 0]
    m = (t >= rec.cmd[0, 0]) & (t <= rec.cmd[-1, 0])
    moving = np.any(np.abs(rec.cmd[:, 1:][:, axes]) > 0, axis=1)
    t_lo = rec.cmd[np.flatnonzero(moving)[0], 0] - 2.0
    t_hi = rec.cmd[np.flatnonzero(moving)[-1], 0] + 6.0
    m &= (t >= t_lo) & (t <= t_hi)
    tt, meas = t[m], rec.flown[m, 1:]

    def model(x: np.ndarray) -> response.Px4Response:
        ax = replace(start, **dict(zip(NAMES, map(float, x), strict=True)))
        return response.Px4Response(vertical=ax) if vertical else response.Px4Response(horizontal=ax)

    def resid(x: np.ndarray) -> np.ndarray:
        sim = simulate(model(x), rec.cmd, meas[0], tt)
        return (sim[:, axes] - meas[:, axes]).ravel()

    x0 = [getattr(start, n) for n in NAMES]
    res = least_squares(resid, x0, bounds=([0.0, 0.2, 0.0, 0.0, 0.01, 0.0],
                                           [0.5, 10.0, 5.0, 3.0, 1.0, 10.0]),
                        diff_step=0.02, max_nfev=60)
    best = replace(start, **dict(zip(NAMES, map(float, res.x), strict=True)))
    return best, float(np.sqrt(np.mean(res.fun ** 2)))


def replay(cmd: np.ndarray, mode: str, plant: str, dt: float = DT) -> stepfit.Record:
    """The mock's FlightModel, hovering at the first setpoint's position in offboard, fed
    the recorded setpoints (rows: time, NED velocity m/s, NED position m) on simulated
    time; its flown NED velocity every 0.02 s as a stepfit.Record."""
    nan3 = np.full(3, np.nan)
    m = flight.FlightModel(position=cmd[0, 4:7].copy(), params=px4.Params(),
                           plant=response.Px4Response() if plant == "px4" else None)
    m.landed, m.armed, m._took_off = px4.IN_AIR, True, True
    t = float(cmd[0, 0])

    def setpoint(row: np.ndarray) -> flight.Setpoint:
        pos = row[4:7] if mode == "posvel" else nan3
        mask = 0x09C0 if mode == "posvel" else 0x09C7
        return flight.Setpoint(t, mask, np.array(pos, float), np.array(row[1:4], float),
                               nan3, 0.0, None)

    m.receive_setpoint(setpoint(cmd[0]))
    m.start_offboard(t)
    flown, next_log = [], t
    while t < cmd[-1, 0]:
        t += dt
        k = max(int(np.searchsorted(cmd[:, 0], t, side="right")) - 1, 0)
        m.receive_setpoint(setpoint(cmd[k]))
        m.step(t, dt)
        if t >= next_log:
            flown.append((t, *m.velocity))
            next_log += 0.02
    return stepfit.Record(cmd=cmd[:, :4], flown=np.array(flown), t0=float(cmd[0, 0]))


def replay_report(out_dir: Path) -> str:
    """Markdown step tables of the mock's plants on the recorded setpoints of out_dir."""
    result = {}
    for mode in ("velocity", "posvel"):
        cmd = np.loadtxt(out_dir / f"{mode}-cmd.csv", delimiter=",", skiprows=1)
        for plant in ("px4", "ideal"):
            rec = replay(cmd, mode, plant)
            result[f"mock {plant} plant, {mode}"] = {
                "steps": [f.row() for f in stepfit.step_fits(rec)],
                "tracking": stepfit.tracking(rec).row(), "takeoff": {}}
    return markdown(result)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == "--replay":
        print(replay_report(Path(args[1])))
        return 0
    if len(args) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    rec, _, _ = _load(Path(args[0]), "velocity")
    for name, axes, start, vertical in (("horizontal", [0, 1], response.HORIZONTAL, False),
                                        ("vertical", [2], response.VERTICAL, True)):
        start_rms = float(np.sqrt(np.mean(fit_residual(rec, axes, start, vertical) ** 2)))
        best, rms = fit(rec, axes, start, vertical)
        print(f"{name}: {best}  rms {rms:.3f} m/s (current figures: {start_rms:.3f} m/s)")
    return 0


def fit_residual(rec, axes: list[int], ax: response.AxisResponse, vertical: bool) -> np.ndarray:
    """Residual (m/s) of given figures over the flight of `axes` (as `fit` scores them)."""
    t = rec.flown[:, 0]
    moving = np.any(np.abs(rec.cmd[:, 1:][:, axes]) > 0, axis=1)
    m = ((t >= rec.cmd[np.flatnonzero(moving)[0], 0] - 2.0)
         & (t <= rec.cmd[np.flatnonzero(moving)[-1], 0] + 6.0))
    model = response.Px4Response(vertical=ax) if vertical else response.Px4Response(horizontal=ax)
    sim = simulate(model, rec.cmd, rec.flown[m, 1:][0], t[m])
    return (sim[:, axes] - rec.flown[m, 1:][:, axes]).ravel()


if __name__ == "__main__":
    raise SystemExit(main())
