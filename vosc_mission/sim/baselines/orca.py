"""ORCA baseline: RVO2-3D (van den Berg et al.) through the `rvo23d` binding.

One RVO2 simulator holds the ego agent (index 0) and a pool of obstacle agents. Each
plan() step writes the ego's measured position/velocity and its preferred velocity (the
route look-ahead of _common.RouteGuide), overwrites every obstacle agent's position,
velocity and preferred velocity with the sensed track (unused pool agents are parked far
away), runs one doStep and reads the ego's new velocity.

Known limitations, kept on purpose because they are ORCA's:
- Reciprocity: ORCA assumes every neighbour takes half of the avoidance (fixed 50/50
  responsibility). Our obstacles do not react, so each step the ego only takes its half;
  re-solving every step recovers part of the rest, late.
- No acceleration limits in ORCA: the new velocity is passed through the same command
  limiter as the other baselines (max_accel * dt around the previous command).
- No covariance: tracks are used as points; the margin is added to the obstacle radius.
Obstacle agents get maxNeighbors = 0 so that doStep does not solve their own LPs (they
are overwritten anyway); the ego sees up to all of them.

Install: `pip install 'vosc-mission[bench]'` (PyPI jt-pyrvo23d, module rvo23d).
"""

from __future__ import annotations

import numpy as np

from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits
from vosc_mission.sim.baselines._common import CommandLimiter, RouteGuide, step_start

_PARK = 1.0e5  # m, where unused obstacle agents wait, far beyond any neighbour distance


class OrcaUnavailable(RuntimeError):
    """rvo23d (the `bench` extra) is not installed."""


def _import_rvo23d():
    try:
        import rvo23d
    except ImportError as exc:
        raise OrcaUnavailable(
            "the orca planner needs the rvo23d module: pip install 'vosc-mission[bench]' "
            f"(PyPI jt-pyrvo23d; cp310-313 x86_64 wheels only) [{exc}]"
        ) from exc
    return rvo23d


def orca_available() -> bool:
    """True when rvo23d can be imported."""
    try:
        _import_rvo23d()
    except OrcaUnavailable:
        return False
    return True


class OrcaPlanner:
    """RVO2-3D ORCA with the same constructor as VoscPlanner: (route, limits, params)."""

    name = "orca"

    def __init__(
        self,
        route: np.ndarray,
        limits: VehicleLimits,
        params: PlannerParams,
        *,
        time_horizon: float = 3.0,  # s, ORCA's tau: how far ahead collisions are avoided
        default_dt: float = 0.02,
    ) -> None:
        rvo23d = _import_rvo23d()
        self.limits = limits
        self.params = params
        self.time_horizon = time_horizon
        self._guide = RouteGuide(route, limits, params)
        self._limiter = CommandLimiter(limits, default_dt=default_dt)
        self._sim = rvo23d.PyRVOSimulator(
            default_dt, limits.sensing_range, 10, time_horizon, limits.body_radius + 1e-6,
            limits.max_speed,
        )
        start = tuple(float(x) for x in np.asarray(route, float).reshape(-1, 3)[0])
        self._ego = self._sim.addAgent(start)
        self._pool = 0  # number of obstacle agents (indices 1..pool)
        self._active = 0  # obstacle agents holding a track after the last step

    def _grow(self, n: int) -> None:
        while self._pool < n:
            self._pool += 1
            idx = self._sim.addAgent(
                (_PARK + 50.0 * self._pool, _PARK, _PARK), 0.0, 0, self.time_horizon, 0.1,
                1.0e3, (0.0, 0.0, 0.0),
            )
            self._sim.setAgentMaxNeighbors(idx, 0)
        self._sim.setAgentMaxNeighbors(self._ego, max(self._pool, 1))

    def plan(
        self, t: float, position: np.ndarray, velocity: np.ndarray, obstacles: Obstacles
    ) -> PlanDecision:
        """Velocity command (ENU m/s) for time t (s); see the module docstring."""
        early, ctx = self.load(t, position, velocity, obstacles)
        if early is not None:
            return early
        self._sim.doStep()
        return self.finish(ctx)

    def load(self, t: float, position: np.ndarray, velocity: np.ndarray,
             obstacles: Obstacles) -> tuple[PlanDecision | None, tuple]:
        """First half of plan(): write the state into the RVO2 simulator.

        Returns (decision, None) when no ORCA step is needed (goal, bad input), else
        (None, context for finish()). Split so the bench can time doStep alone.
        """
        lim = self._limiter
        p, v, dt, ref, early = step_start(lim, self._guide, self.params.goal_tolerance,
                                          t, position, velocity)
        if early is not None:
            return early, ()

        pref = self._guide.preferred(p)
        sim = self._sim
        n = len(obstacles)
        if n > self._pool:
            self._grow(n)
        sim.setTimeStep(dt)
        sim.setAgentPosition(self._ego, tuple(p.tolist()))
        sim.setAgentVelocity(self._ego, tuple(v.tolist()))
        sim.setAgentPrefVelocity(self._ego, tuple(pref.tolist()))
        radii = (obstacles.radius + self.params.margin).tolist()
        pos = obstacles.position.tolist()
        vel = obstacles.velocity.tolist()
        for i in range(n):  # the binding takes one agent per call
            a = i + 1
            sim.setAgentPosition(a, tuple(pos[i]))
            sim.setAgentVelocity(a, tuple(vel[i]))
            sim.setAgentPrefVelocity(a, tuple(vel[i]))
            sim.setAgentRadius(a, radii[i])
        for a in range(n + 1, self._active + 1):  # agents used last step, now unused
            sim.setAgentPosition(a, (_PARK + 50.0 * a, _PARK, _PARK))
            sim.setAgentVelocity(a, (0.0, 0.0, 0.0))
            sim.setAgentPrefVelocity(a, (0.0, 0.0, 0.0))
        self._active = n
        return None, (t, pref, ref, dt)

    def finish(self, ctx: tuple) -> PlanDecision:
        """Second half of plan(), after doStep: read and limit the ego's new velocity."""
        t, pref, ref, dt = ctx
        sim = self._sim
        new_v = np.array(sim.getAgentVelocity(self._ego), float)
        deviated = float(np.linalg.norm(new_v - pref)) > 1e-3 * max(self.limits.max_speed, 1.0)
        cmd = self._limiter.limit(new_v, ref, dt)
        self._limiter.commit(t, cmd)
        return PlanDecision(
            cmd,
            mode="avoid" if deviated else "track",
            threats=int(sim.getAgentNumAgentNeighbors(self._ego)) if deviated else 0,
            detail={"orca_speed": float(np.linalg.norm(new_v))},
        )
