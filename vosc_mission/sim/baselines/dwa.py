"""A 3D dynamic window approach (DWA) baseline planner.

Each step: sample velocity commands inside the dynamic window (a ball of radius
max_accel * dt around the current command, dt = time between successive plan() calls)
intersected with the max-speed ball; roll every sample forward over a short horizon
(the vehicle accelerating at max_accel from its measured velocity to the sample, the
sensed obstacles moving at constant velocity); discard samples that come closer than the
expanded radius (obstacle + body radius + margin) within the horizon; score the rest on
heading toward the route (the look-ahead point of _common.RouteGuide), clearance and
speed. Vectorised over samples x time x obstacles. No covariance inflation (DWA has none).
"""

from __future__ import annotations

import math

import numpy as np

from vosc_mission.core.types import Obstacles, PlanDecision, PlannerParams, VehicleLimits
from vosc_mission.sim.baselines._common import (
    CommandLimiter,
    RouteGuide,
    clip_norms,
    step_start,
)


def _unit_ball_samples(n_dirs: int, shells: tuple[float, ...]) -> np.ndarray:
    """Points of the unit ball: the centre plus `n_dirs` Fibonacci directions per shell."""
    i = np.arange(n_dirs) + 0.5
    z = 1.0 - 2.0 * i / n_dirs
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    pts = [np.zeros((1, 3))] + [dirs * s for s in shells]
    return np.vstack(pts)


class DwaPlanner:
    """3D DWA with the same constructor as VoscPlanner: (route, limits, params)."""

    name = "dwa"

    def __init__(
        self,
        route: np.ndarray,
        limits: VehicleLimits,
        params: PlannerParams,
        *,
        horizon: float = 2.0,  # s, rollout length
        steps: int = 12,  # rollout segments (continuous closest approach per segment)
        weights: tuple[float, float, float] = (1.0, 0.6, 0.3),  # heading, clearance, speed
        n_dirs: int = 40,
        shells: tuple[float, ...] = (0.5, 1.0),
        default_dt: float = 0.02,
    ) -> None:
        self.limits = limits
        self.params = params
        self.horizon = horizon
        self.steps = steps
        self.weights = weights
        self._guide = RouteGuide(route, limits, params)
        self._limiter = CommandLimiter(limits, default_dt=default_dt)
        self._unit = _unit_ball_samples(n_dirs, shells)
        self._taus = np.linspace(0.0, horizon, steps + 1)  # (T+1,)
        # clearance that earns the full clearance score (m): scale of the scene
        self._clear_cap = max(0.5, 0.25 * limits.sensing_range)

    def plan(
        self, t: float, position: np.ndarray, velocity: np.ndarray, obstacles: Obstacles
    ) -> PlanDecision:
        """Velocity command (ENU m/s) for time t (s); see the module docstring."""
        lim = self._limiter
        p, v, dt, ref, early = step_start(lim, self._guide, self.params.goal_tolerance,
                                          t, position, velocity)
        if early is not None:
            return early

        pref = self._guide.preferred(p)
        a_max, v_max = self.limits.max_accel, self.limits.max_speed
        w = a_max * dt
        greedy = lim.limit(pref, ref, dt)
        samples = np.vstack([greedy[None, :], ref + w * self._unit])
        samples = clip_norms(samples, v_max)  # (K, 3)

        clear, escape = self._clearance(p, v, samples, obstacles)  # (K,) m, (K,)
        ok = clear > 0.0
        threats = 0
        if len(obstacles):
            threats = int(self._threats(p, v, ref, obstacles))

        if not ok.any():
            # every sample meets an obstacle within the horizon (or we are inside one):
            # the latest first contact, then the largest mean clearance over the horizon
            k = int(np.argmax(escape))
            mode = "brake"
        else:
            wh, wc, ws = self.weights
            sp = np.linalg.norm(samples, axis=1)
            pn = float(np.linalg.norm(pref))
            if pn > 1e-9:
                cosang = samples @ pref / (np.maximum(sp, 1e-9) * pn)
                cosang = np.where(sp > 1e-9, cosang, 0.0)
            else:
                cosang = np.zeros(len(samples))
            heading = 0.5 * (1.0 + cosang)
            speed = 1.0 - np.abs(sp - pn) / max(v_max, 1e-9)
            clear_score = np.minimum(np.where(np.isfinite(clear), clear, self._clear_cap),
                                     self._clear_cap) / self._clear_cap
            score = wh * heading + wc * clear_score + ws * speed
            score = np.where(ok, score, -np.inf)
            k = int(np.argmax(score))
            mode = "avoid" if (threats or not ok.all()) else "track"
        cmd = lim.limit(samples[k], ref, dt)
        lim.commit(t, cmd)
        return PlanDecision(
            cmd,
            mode=mode,
            threats=threats,
            detail={"min_clearance_m": float(clear[k]), "samples": float(len(samples))},
        )

    def _rollout(self, p: np.ndarray, v: np.ndarray, samples: np.ndarray) -> np.ndarray:
        """Vehicle positions (K, T+1, 3) m: from (p, v) accelerating at max to each sample."""
        a_max = self.limits.max_accel
        delta = samples - v  # (K, 3)
        t_acc = np.linalg.norm(delta, axis=1) / a_max  # (K,) s
        tau = self._taus[None, :]  # (1, T+1)
        ta = np.maximum(t_acc[:, None], 1e-9)
        frac = np.where(tau < ta, tau * tau / (2.0 * ta), tau - 0.5 * t_acc[:, None])
        return p + v * tau[..., None] + delta[:, None, :] * frac[..., None]

    def _clearance(
        self, p: np.ndarray, v: np.ndarray, samples: np.ndarray, obs: Obstacles
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per sample (K,): min over horizon and obstacles of centre distance - expanded
        radius (m), and an escape score for when every sample collides: index of the first
        colliding segment plus a squashed time-mean clearance (larger = better)."""
        if len(obs) == 0:
            inf = np.full(len(samples), np.inf)
            return inf, inf
        traj = self._rollout(p, v, samples)  # (K, T+1, 3)
        op = obs.position[None, :, :] + obs.velocity[None, :, :] * self._taus[:, None, None]
        rel = traj[:, :, None, :] - op[None, :, :, :]  # (K, T+1, N, 3)
        r0 = rel[:, :-1]
        dr = rel[:, 1:] - r0
        # closest approach on each straight segment between rollout samples
        num = -np.einsum("ktnj,ktnj->ktn", r0, dr)
        den = np.einsum("ktnj,ktnj->ktn", dr, dr)
        s = np.clip(num / np.maximum(den, 1e-12), 0.0, 1.0)
        closest = r0 + dr * s[..., None]
        dist = np.sqrt(np.einsum("ktnj,ktnj->ktn", closest, closest))  # (K, T, N)
        expanded = obs.radius + self.limits.body_radius + self.params.margin  # (N,)
        per_seg = (dist - expanded).min(axis=2)  # (K, T)
        hit = per_seg <= 0.0
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), per_seg.shape[1])
        # penetration already at the start is common to all samples: rank by mean clearance
        escape = first + 0.5 * (1.0 + np.tanh(per_seg.mean(axis=1)))
        return per_seg.min(axis=1), escape

    def _threats(self, p: np.ndarray, v: np.ndarray, ref: np.ndarray, obs: Obstacles) -> int:
        """Obstacles met within the horizon if the current command were kept."""
        traj = self._rollout(p, v, ref[None, :])[0]  # (T+1, 3)
        op = obs.position[None] + obs.velocity[None] * self._taus[:, None, None]  # (T+1,N,3)
        dist = np.linalg.norm(traj[:, None, :] - op, axis=2).min(axis=0)  # (N,)
        expanded = obs.radius + self.limits.body_radius + self.params.margin
        return int(np.count_nonzero(dist < expanded))
