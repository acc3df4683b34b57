"""The planner's scene, once per loop pass: the vehicle with its flown and commanded
velocity, the obstacles at their radius and at the planner's inflated radius R~, the
collision cones of the threatening obstacles, the global B-spline and the current local
trajectory, as Foxglove scene messages (viz.scene_msgs) handed to a sink.

Channels (the sink's topics; mcaplog.CHANNELS registers them):

  /scene          foxglove.SceneUpdate  every 1/rate_hz s of mission time (SCENE_HZ;
                                        the service's log with no live view: RECORD_HZ,
                                        `flight_scene_hz`): entities
                                        `vehicle`, `obstacle/<id>`, `cone/<id>` (the
                                        topic is cleared first, so gone ones vanish)
  /scene/global   foxglove.SceneUpdate  entity `global`: when the planner's global
                                        trajectory is new (start, rebuilt at connect)
  /scene/local    foxglove.SceneUpdate  entity `local` when the planner made a new local
                                        trajectory, its deletion when it dropped it
  /planner/cones  vosc.Cones            with each /scene: the cones drawn, as numbers,
                                        and the speed, command and clearance (plots)

The cones are the relative collision cones of core.cones (apex at the vehicle, axis to
the obstacle centre, half-angle asin(R~/d)) with the radii the VOSC planner avoids (its
surprise inflation (planner.avoid.surprise) of moving obstacles, body radius, margin, covariance at its risk). An
obstacle threatens when its cone holds the relative velocity of the flown or of the
commanded velocity (in range, approaching, time to collision within the horizon); the
planner's own test uses its reference velocity, which it does not expose.

Cost per pass: two identity tests; per scene tick (10 Hz): two compiled cone calls and
the messages of at most MAX_OBSTACLES obstacles (measured: docs/foxglove.md), ~1 ms of
CPU, which is why a flight records its scene at RECORD_HZ unless a live view shows it.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from vosc_mission.core.cones import cones_of, risk_quantile
from vosc_mission.core.types import Obstacles
from vosc_mission.viz import scene_msgs as sm

SCENE_HZ = 10.0  # /scene and /planner/cones per second of mission time
RECORD_HZ = 2.0  # the same in a flight's log while no live view serves (~1 ms a pass)
ARROW_S = 1.0  # s: a velocity arrow is the distance covered in this time
MAX_OBSTACLES = 24  # nearest obstacles drawn per scene (bounds the per-tick cost)
PATH_STEP_S = 0.1  # s between the global trajectory's drawn points
MAX_PATH_POINTS = 2000
MAX_LOCAL_POINTS = 300
MIN_VEHICLE_RADIUS = 0.2  # m, the vehicle's sphere when its body radius is smaller

Sink = Callable[[str, float, dict[str, Any]], None]  # (topic, time on the file's clock s, msg)


def flight_scene_hz() -> float:
    """The scene rate of a flight (Hz of mission time): SCENE_HZ while a live view serves
    (viz.live), else RECORD_HZ for the log alone."""
    from vosc_mission.viz import live

    return SCENE_HZ if live.active() is not None else RECORD_HZ


def _v(a: np.ndarray) -> list[float]:
    return [round(float(x), 4) for x in a]


class SceneRecorder:
    """Scene messages of one flight or simulation, given to `sink` as they are made.

    `vehicle` and `params` (core.types.VehicleLimits, PlannerParams) are the mission's; a
    planner that carries its own `limits` and `params` (rebuilt for PX4's limits) wins.
    """

    def __init__(self, vehicle: Any, params: Any, sink: Sink, rate_hz: float = SCENE_HZ) -> None:
        self.vehicle, self.params = vehicle, params
        self.sink = sink
        self.period = 1.0 / rate_hz
        self._next_t = -math.inf
        self._global_src: Any = None
        self._local_src: Any = None
        self.scenes = 0  # /scene messages made
        self.failed: str | None = None  # why the scene stopped, if it did
        self.paths = 0  # /scene/global and /scene/local messages made

    def on_cycle(self, time_s: float, t: float, pos: np.ndarray, vel: np.ndarray,
                 cmd: np.ndarray, obstacles: Obstacles, planner: Any, mode: str = "",
                 sensed: Obstacles | None = None) -> None:
        """One loop pass at mission time t (s), stamped time_s (the file's clock, s).

        `obstacles` are drawn (the nearest MAX_OBSTACLES); the cones are those of `sensed`
        (default: `obstacles`), what the planner was given. Never raises: on any failure
        (a bug, a planner without the expected state) the scene stops, `failed` says why
        and the event `scene_failed` goes to the sink's /events; the loop goes on."""
        if self.failed is not None:
            return
        try:
            self._cycle(time_s, t, pos, vel, cmd, obstacles, planner, mode, sensed)
        except Exception as exc:  # noqa: BLE001 - the scene must never stop a flight
            self.failed = f"{type(exc).__name__}: {exc}"
            with contextlib.suppress(Exception):
                self.sink("/events", time_s, {"t": t, "event": "scene_failed",
                                              "fields": {"error": self.failed}})

    def _cycle(self, time_s: float, t: float, pos: np.ndarray, vel: np.ndarray,
               cmd: np.ndarray, obstacles: Obstacles, planner: Any, mode: str,
               sensed: Obstacles | None) -> None:
        traj = getattr(planner, "trajectory", None)
        if traj is not None and traj is not self._global_src:
            self._global_src = traj
            self._send_global(time_s, traj)
        local = getattr(planner, "_local", None)  # VoscPlanner's current local Tracker
        if local is not self._local_src:
            self._local_src = local
            self._send_local(time_s, local)
        if t < self._next_t:
            return
        self._next_t = t + self.period if t >= self._next_t + self.period else self._next_t + self.period
        self._send_scene(time_s, t, np.asarray(pos, float), np.asarray(vel, float),
                         np.asarray(cmd, float), obstacles,
                         obstacles if sensed is None else sensed, planner, mode)

    # ---- paths -------------------------------------------------------------------------

    def _send_global(self, time_s: float, traj: Any) -> None:
        dur = float(traj.duration)
        n = int(min(max(math.ceil(dur / PATH_STEP_S), 1), MAX_PATH_POINTS)) + 1
        pts = np.asarray(traj.position(np.linspace(0.0, dur, n)), float).reshape(-1, 3)
        ent = sm.entity(time_s, "global", {"duration_s": round(dur, 3),
                                           "length_m": round(float(getattr(traj, "arc_length", 0.0)), 3)},
                        lines=[sm.line_strip(pts, sm.GLOBAL, 0.06)])
        self.sink("/scene/global", time_s, sm.update(time_s, [ent]))
        self.paths += 1

    def _send_local(self, time_s: float, local: Any) -> None:
        pts = getattr(local, "pos", None)
        if local is None or pts is None or len(pts) < 2:
            self.sink("/scene/local", time_s, sm.update(time_s, [], delete=("local",)))
        else:
            step = max(1, math.ceil(len(pts) / MAX_LOCAL_POINTS))
            pts = np.vstack([pts[::step], pts[-1:]])
            ent = sm.entity(time_s, "local", {"duration_s": round(float(local.duration), 3)},
                            lines=[sm.line_strip(pts, sm.LOCAL, 0.1)])
            self.sink("/scene/local", time_s, sm.update(time_s, [ent]))
        self.paths += 1

    # ---- the scene ---------------------------------------------------------------------

    def _send_scene(self, time_s: float, t: float, pos: np.ndarray, vel: np.ndarray,
                    cmd: np.ndarray, obstacles: Obstacles, sensed: Obstacles, planner: Any,
                    mode: str) -> None:
        lim = getattr(planner, "limits", None) or self.vehicle
        prm = getattr(planner, "params", None) or self.params
        body = float(lim.body_radius)
        ents = [sm.entity(
            time_s, "vehicle", {"t": round(t, 3), "mode": mode,
                                "speed_mps": round(float(np.linalg.norm(vel)), 3),
                                "command_mps": round(float(np.linalg.norm(cmd)), 3)},
            spheres=[sm.sphere(pos, max(body, MIN_VEHICLE_RADIUS), sm.VEHICLE)],
            arrows=[sm.arrow(pos, vel * ARROW_S, sm.FLOWN, 0.1),
                    sm.arrow(pos, cmd * ARROW_S, sm.COMMAND, 0.1)])]
        cones: list[dict[str, Any]] = []
        inflated: dict[str, float] = {}
        if len(sensed):
            speed = np.sqrt(np.einsum("ij,ij->i", sensed.velocity, sensed.velocity))
            rad = sensed.radius + prm.avoid.surprise * speed
            z = risk_quantile(prm.risk)
            args = (sensed.position, sensed.velocity, rad, sensed.covariance, body,
                    prm.margin, z, lim.sensing_range, prm.horizon)
            by_v, by_c = cones_of(pos, vel, *args), cones_of(pos, cmd, *args)
            inflated = dict(zip(sensed.ids, by_v.radius.tolist(), strict=True))
            for i in np.flatnonzero(by_v.threat | by_c.threat):
                oid = sensed.ids[i]
                d, r = float(by_v.dist[i]), float(by_v.radius[i])
                alpha, u = float(by_v.alpha[i]), by_v.u[i]
                length = (d * d - r * r) / d  # apex to the circle where the cone touches R~
                which = ("both" if by_v.threat[i] and by_c.threat[i]
                         else "flown" if by_v.threat[i] else "command")
                ttc = float(by_v.ttc[i] if by_v.threat[i] else by_c.ttc[i])
                cones.append({"id": oid, "apex": _v(pos), "axis": _v(u),
                              "half_angle_deg": round(math.degrees(alpha), 3),
                              "distance": round(d, 4), "radius": round(r, 4),
                              "length": round(length, 4), "ttc": round(ttc, 3), "by": which})
                v_rel = (vel if by_v.threat[i] else cmd) - sensed.velocity[i]
                ents.append(sm.entity(
                    time_s, f"cone/{oid}", {"obstacle": oid, "half_angle_deg": cones[-1]["half_angle_deg"],
                                            "ttc_s": cones[-1]["ttc"], "by": which},
                    cylinders=[sm.cone(pos, u, alpha, length, sm.CONE)],
                    arrows=[sm.arrow(pos, v_rel * ARROW_S, sm.LOCAL, 0.06)]))
        ents += self._obstacles(time_s, pos, obstacles, inflated,
                                body + float(prm.margin), float(prm.avoid.surprise))
        self.sink("/scene", time_s, sm.update(time_s, ents, clear=True))
        near, clearance = _nearest(pos, obstacles, body)
        self.sink("/planner/cones", time_s, {
            "t": round(t, 4), "speed_mps": round(float(np.linalg.norm(vel)), 4),
            "command_mps": round(float(np.linalg.norm(cmd)), 4), "clearance_m": clearance,
            "nearest_id": near, "cones": cones})
        self.scenes += 1

    def _obstacles(self, time_s: float, pos: np.ndarray, obs: Obstacles,
                   inflated: dict[str, float], extra: float,
                   surprise: float) -> list[dict[str, Any]]:
        """Entities of the nearest MAX_OBSTACLES obstacles: sphere, R~ shell, velocity."""
        n = len(obs)
        if n == 0:
            return []
        idx = np.arange(n)
        if n > MAX_OBSTACLES:
            gap = np.linalg.norm(obs.position - pos, axis=1) - obs.radius
            idx = np.sort(np.argpartition(gap, MAX_OBSTACLES - 1)[:MAX_OBSTACLES])
        c, v, r = obs.position[idx], obs.velocity[idx], obs.radius[idx]
        ids = [obs.ids[i] for i in idx.tolist()]
        speed = np.sqrt(np.einsum("ij,ij->i", v, v))
        default = r + surprise * speed + extra  # R~ without a covariance (not sensed)
        big = np.array([inflated.get(oid, d) for oid, d in zip(ids, default.tolist(),
                                                                strict=True)])
        real = sm.spheres(c, r, sm.OBSTACLE)
        shell = sm.spheres(c, big, sm.INFLATED)
        arrow = sm.arrows(c, v * ARROW_S, sm.OBSTACLE_VEL, 0.08)
        meta = zip(np.round(r, 3).tolist(), np.round(big, 3).tolist(),
                   np.round(speed, 3).tolist(), strict=True)
        return [sm.entity(time_s, f"obstacle/{oid}",
                          {"radius_m": ri, "inflated_m": bi, "speed_mps": si},
                          spheres=[a, b], arrows=[w])
                for oid, a, b, w, (ri, bi, si) in zip(ids, real, shell, arrow, meta,
                                                      strict=True)]


def _nearest(pos: np.ndarray, obs: Obstacles, body: float) -> tuple[str | None, float | None]:
    """(id, clearance m: centre distance - radius - body radius) of the nearest obstacle."""
    if len(obs) == 0:
        return None, None
    gap = np.linalg.norm(obs.position - pos, axis=1) - obs.radius - body
    k = int(np.argmin(gap))
    return obs.ids[k], round(float(gap[k]), 4)


class SimulationScene:
    """The simulator's scene: its messages kept for flight.mcap (`keep`) and, while a live
    view serves (viz.live), published as they are made together with the vehicle, command,
    decision and obstacle channels, each step held back to real time (mission time t is
    wall time since the first step)."""

    def __init__(self, vehicle: Any, params: Any, keep: bool, view: Any = None) -> None:
        self.messages: list[tuple[str, float, dict[str, Any]]] = []
        self._keep = keep
        self._view = view
        self._wall0: float | None = None
        self.recorder = SceneRecorder(vehicle, params, self._sink)

    def on_step(self, t: float, pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray,
                truth: Obstacles, sensed: Obstacles, planner: Any, decision: Any,
                plan_s: float) -> None:
        """One simulation step at mission time t (s): `truth` drawn, `sensed` planned with."""
        if self._view is not None:
            self._pace(t)
            self._publish_step(t, pos, vel, cmd, truth, sensed, decision, plan_s)
        self.recorder.on_cycle(t, t, pos, vel, cmd, truth, planner, decision.mode, sensed)

    def _pace(self, t: float) -> None:
        import time

        now = time.monotonic()
        if self._wall0 is None:
            self._wall0 = now - t
        wait = self._wall0 + t - now
        if wait > 0.0:
            time.sleep(wait)

    def _publish_step(self, t: float, pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray,
                      truth: Obstacles, sensed: Obstacles, decision: Any, plan_s: float) -> None:
        """The per-step channels, as write_simulation writes them at the end."""
        self._send("/vehicle/state", t, {"t": t, "position": pos, "velocity": vel})
        self._send("/command", t, {"t": t, "velocity": cmd})
        self._send("/planner/decision", t, {
            "t": t, "mode": decision.mode, "threats": int(decision.threats),
            "replanned": bool(decision.replanned), "sensed": len(sensed),
            "plan_ms": plan_s * 1e3})
        if len(truth):
            self._send("/obstacles", t, {"t": t, "obstacles": [
                {"id": i, "position": p, "velocity": v, "radius": r, "sigma": 0.0}
                for i, p, v, r in zip(truth.ids, truth.position.tolist(),
                                      truth.velocity.tolist(), truth.radius.tolist(),
                                      strict=True)]})

    def _send(self, topic: str, time_s: float, msg: dict[str, Any]) -> None:
        from vosc_mission.mcaplog import encode, to_ns

        self._view.publish(topic, to_ns(time_s), encode(msg))

    def _sink(self, topic: str, time_s: float, msg: dict[str, Any]) -> None:
        if self._keep:
            self.messages.append((topic, time_s, msg))
        if self._view is not None:
            self._send(topic, time_s, msg)


def simulation_scene(mission: Any, keep: bool) -> SimulationScene | None:
    """The simulator's scene for `mission` (kept for flight.mcap when `keep`, live while a
    view serves), or None when it would go nowhere (no flight.mcap, no live view)."""
    from vosc_mission.viz import live

    view = live.active()
    if not keep and view is None:
        return None
    return SimulationScene(mission.vehicle, mission.planner, keep, view)
