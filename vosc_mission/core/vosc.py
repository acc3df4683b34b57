"""Velocity-obstacle spherical crowns (VOSC, paper Sec. II-C and III-A) and the avoidance
velocity they imply.

Velocity space, ENU, m/s; angles in rad. A cone i has apex v_obs_i (absolute velocity
space), axis u_i and half angle alpha_i; the "speed sphere" is |v| = s. Every solution
returned by `avoid` is checked against the *exact* cones (ray/sphere test with the time
horizon and the velocity-change model), so the cap-circle approximations only generate
candidates. The search runs in the compiled kernels (`core.vosc_kernel` and the stage
modules it imports; docs/planner.md maps each paper equation to its function); this
module holds the Python entry points `avoid` and `decide` and the search budget.
The paper's closed forms as plain numpy (VOSC parameters, minimum deflection) are the
test oracles in tests/oracles.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vosc_mission.core import vosc_kernel as kernel
from vosc_mission.core.cones import NO_COV, Cones
from vosc_mission.core.guidance import RateLimiter, Tracker, as_f64
from vosc_mission.core.types import Obstacles


@dataclass(frozen=True)
class SearchBudget:
    """How much the VOSC search may try per decision (defaults: the flown ones).

    samples: generatrices sampled per cone boundary; max_generators: the most urgent
    threats whose boundaries generate candidates; batch_budget: candidates x cones per
    batch (with hundreds of cones fewer samples and generators); cascade: cones tested
    first against every candidate (more than 2 x cascade cones: the rest only while their
    time bound can still matter; the answer is the same as the full test).
    """

    samples: int = kernel.SAMPLES
    max_generators: int = kernel.MAX_GENERATORS
    batch_budget: int = kernel.BATCH_BUDGET
    cascade: int = kernel.CASCADE


DEFAULT_BUDGET = SearchBudget()
_MODES = {kernel.FREE: "free", kernel.AVOID: "avoid", kernel.SPEED: "speed",
          kernel.BRAKE: "brake", kernel.ESCAPE: "escape"}


def tangent_basis(u: np.ndarray, v_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (w1, w2) perpendicular to the unit axes u (N, 3).

    w1 is the direction of v_rel's component across the axis (the plane of u and v_rel,
    w in Eq. 13). Head-on (beta = 0) or v_rel = 0 leaves it undefined: the tie-break is
    "climb" (world up projected across u), or east when u is vertical. w2 = u x w1.
    """
    u = np.ascontiguousarray(np.asarray(u, float).reshape(-1, 3))
    v_rel = np.ascontiguousarray(np.asarray(v_rel, float).reshape(-1, 3))
    return kernel.tangent_basis_k(u, v_rel)


def cap_intersections(
    m1: np.ndarray, b1: np.ndarray, m2: np.ndarray, b2: np.ndarray, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """Both intersection points K of cap boundary circles (axes m, angular radii b; Eq. 27).

    m1, m2 (P, 3) unit, b1, b2 (P,) rad. Returns (K (P, 2, 3) m/s on |v| = speed,
    ok (P,)); ok is false for coaxial caps or circles that do not meet.
    """
    def rows(x):
        return np.ascontiguousarray(np.asarray(x, float).reshape(-1, 3))

    def flat(x):
        return np.ascontiguousarray(np.asarray(x, float).reshape(-1))

    return kernel.cap_intersections_k(rows(m1), flat(b1), rows(m2), flat(b2), float(speed))


@dataclass(frozen=True)
class Avoidance:
    """Result of `avoid`.

    velocity (3,) m/s; mode: "free" (desired velocity already safe), "avoid" (same speed,
    deflected), "speed" (speed changed), "brake" (no safe velocity: zero or the least bad
    one: largest miss distance and time to collision), "escape" (inside an inflated
    radius: along the contact normal); threats: cones the desired velocity was in; deflection (rad) between
    desired and chosen velocity; feasible: outside every relevant cone; min_ttc (s) of the
    chosen velocity over relevant cones (inf when none); candidates evaluated.
    """

    velocity: np.ndarray
    mode: str
    threats: int
    deflection: float
    feasible: bool
    min_ttc: float
    candidates: int = 0


def _flags(x: np.ndarray, n: int) -> np.ndarray:
    if type(x) is np.ndarray and x.dtype == np.bool_ and x.shape == (n,) and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(np.asarray(x, dtype=bool).reshape(n))


def avoid(
    v_des: np.ndarray,
    cones: Cones,
    max_speed: float,
    horizon: float = np.inf,
    pad: float = 1e-4,
    v_now: np.ndarray | None = None,
    max_accel: float = np.inf,
    latency: float = 0.0,
    buffer: float = 0.3,
    push_gain: float = 2.0,
    spare: float = 0.0,
    commit: float = 0.0,
    budget: SearchBudget = DEFAULT_BUDGET,
) -> Avoidance:
    """The velocity closest to `v_des` (3,) m/s that leaves every relevant cone.

    `cones` must be computed for the same vehicle state (any velocity: the threat test
    here uses v_des). Relevant cones: in sensing range, outside the radius and reachable
    within `horizon` (s) at max_speed. Order of preference: v_des itself; same speed,
    least deflection (one threat: the paper's near-generatrix point B; two or more: the
    best of cap-circle intersections K, Eq. 27, and `budget.samples` generatrices per cone
    of the exact boundary of the union, refined on a 9-point finer grid, for the
    `budget.max_generators` most urgent threats, then once more with the cones blocking
    the candidates nearest
    v_des); other speeds (0.75, 0.5, 0.25 of it, half way to and at max_speed; closest to
    v_des wins); zero velocity and eight dodges; the least bad candidate (largest closest
    approach to the most urgent obstacle, then largest time to collision). Inside an inflated radius: escape along the contact normal at max_speed.

    `pad` (rad) widens the cones when generating boundary candidates so they are outside
    with a margin. With the current velocity `v_now` (m/s) and `max_accel` (m/s^2) a
    candidate must also stay clear while the vehicle changes to it: it keeps v_now for
    `latency` s, ramps linearly to v at max_accel (tau = |v - v_now| / max_accel), then
    flies v; the ramp (a quadratic Bezier in the relative frame, split once) is tested by
    its control polygon against R~, the flight after it by the exact ray/sphere test, and
    boundary candidates are generated on the cone re-seen from the point reached after
    latency + tau/2. When contact within the latency is certain, only the least bad of
    stop, dodges and slower v_des is sought. Obstacles closer than R~ + `buffer` (m)
    first remove the approaching part of v_des and add an outward push of push_gain (1/s)
    times the intrusion. Candidates are generated on cones widened by `spare` (m) when
    that keeps the vehicle outside; the safety test always uses R~. `commit` (rad/rad)
    adds that share of the turn away from v_now to the cost. Cost: deflection (rad) plus
    half the relative speed change (standing still costs 90 deg).

    With more than 2 `budget.cascade` cones every candidate first meets the cascade cones with
    the smallest lower bound on their reported time to collision, L = (2/3)(|d| - R~) /
    max(|w|, s + |v_obs|); only candidates these leave free meet the rest, and the
    least-bad choice completes the best bounds by branch and bound, so the answer is the
    same as with the full test (`cascade` large: no cascade). Candidates per batch are
    capped near budget.batch_budget / cones (fewer samples and generators for hundreds
    of cones).
    """
    v_des = as_f64(v_des, (3,))
    s_des = math.sqrt(float(v_des @ v_des))  # inf or NaN for any non-finite component
    if not math.isfinite(s_des):
        v_des, s_des = np.zeros(3), 0.0
    if s_des > max_speed:
        v_des = v_des * (max_speed / s_des)
    n = len(cones.dist)
    ramp = v_now is not None and math.isfinite(max_accel) and max_accel > 0.0
    vn = np.zeros(3) if v_now is None else as_f64(v_now, (3,))
    s_now = 0.0 if v_now is None else math.sqrt(float(vn @ vn))
    prm = kernel.search_params(
        max_speed=max_speed, horizon=horizon, pad=pad, buffer=buffer, push_gain=push_gain,
        spare=spare, commit=commit, latency=latency, max_accel=max_accel,
        samples=budget.samples, max_generators=budget.max_generators, cascade=budget.cascade,
        batch_budget=budget.batch_budget)
    v, mode, threats, deflection, feasible, min_ttc, n_cand = kernel.avoid_kernel(
        v_des, as_f64(cones.d, (n, 3)), as_f64(cones.dist, (n,)), as_f64(cones.u, (n, 3)),
        as_f64(cones.radius, (n,)), as_f64(cones.v_obs, (n, 3)), as_f64(cones.ttc, (n,)),
        _flags(cones.inside, n), _flags(cones.in_range, n), prm,
        kernel.Motion(ramp, vn, s_now))
    return Avoidance(v, _MODES[mode], int(threats), float(deflection), bool(feasible),
                     float(min_ttc), int(n_cand))


def decide_params(*, surprise: float, extra: float, z: float, horizon: float,
                  sensing_range: float, max_accel: float, latency: float,
                  min_safe_speed: float, cruise: float, sensing_limit: bool,
                  max_speed: float, buffer: float, spare: float, commit: float,
                  pad: float = 1e-4, push_gain: float = 2.0,
                  budget: SearchBudget = DEFAULT_BUDGET, max_up: float = math.inf,
                  max_down: float = math.inf,
                  max_xy: float = math.inf) -> kernel.SearchParams:
    """The parameter record of `decide`: surprise (s), extra = body radius + margin (m),
    z (risk quantile), horizon (s), sensing_range (m), max_accel (m/s^2), latency (s),
    min_safe_speed and cruise (m/s; the sensing-limited speed lies in
    [min(min_safe_speed, cruise), cruise]), sensing_limit (cap the reference at it),
    then `avoid`'s arguments of the same names, and the autopilot's box (m/s: up, down,
    horizontal speed bounds; inf = none) every velocity is tested in."""
    return kernel.search_params(
        max_speed=max_speed, horizon=horizon, pad=pad, buffer=buffer, push_gain=push_gain,
        spare=spare, commit=commit, latency=latency, max_accel=max_accel,
        samples=budget.samples, max_generators=budget.max_generators, cascade=budget.cascade,
        batch_budget=budget.batch_budget, surprise=surprise, extra=extra, z=z,
        sensing_range=sensing_range, floor=min(min_safe_speed, cruise), cruise=cruise,
        cap=sensing_limit, max_up=max_up, max_down=max_down, max_xy=max_xy)


_new = object.__new__


def decide(position: np.ndarray, v_ref: np.ndarray, v_now: np.ndarray,
           obstacles: Obstacles, n_sensed: int, cone_range: float, kp: kernel.SearchParams
           ) -> tuple[Avoidance, np.ndarray, float]:
    """(avoidance, capped v_ref (3,) m/s, sensing-limited speed m/s) of one planner step
    in one compiled call (kernel.decide_kernel): the radii inflated by `surprise` s of
    each obstacle's speed, v_ref capped at the sensing-limited speed of the first
    `n_sensed` obstacles, their relative cones for the capped v_ref (centres beyond
    cone_range m never threats) and `avoid` from v_now, with the parameter record kp
    (`decide_params`). The same numbers as those steps one by one (VoscPlanner's
    reference path: _surprise_radii, safe_speed, clip_norm, cones_of, avoid)."""
    n = len(obstacles.radius)
    cov = obstacles.covariance
    has_cov = cov is not None
    (v_cap, v_safe, v, mode, threats, deflection, feasible, min_ttc,
     n_cand) = kernel.decide_kernel(
        as_f64(position, (3,)), as_f64(v_ref, (3,)), as_f64(v_now, (3,)),
        as_f64(obstacles.position, (n, 3)), as_f64(obstacles.velocity, (n, 3)),
        as_f64(obstacles.radius, (n,)), as_f64(cov, (n, 3, 3)) if has_cov else NO_COV, has_cov,
        n_sensed, float(cone_range), kp)
    av = _new(Avoidance)  # the frozen dataclass's __init__ costs ~1.5 us: same object
    av.__dict__.update(velocity=v, mode=_MODES[mode], threats=threats, deflection=deflection,
                       feasible=feasible, min_ttc=min_ttc, candidates=n_cand)
    return av, v_cap, v_safe


class _Line:
    """A 2 s straight trajectory at 1 m/s along x (warm_up's tracking input)."""

    duration = 2.0

    def position(self, t: np.ndarray) -> np.ndarray:
        return np.outer(np.asarray(t, float), [1.0, 0.0, 0.0])

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return np.outer(np.ones_like(np.asarray(t, float)), [1.0, 0.0, 0.0])


def warm_up(part: str = "all") -> None:
    """Ready the planner's compiled kernels (this search, the cones, the route-blockage
    scan and the tracking steps of core.guidance): compiled on the first run on a machine
    (about 50 s of one x86 core), then loaded (~0.3-0.9 s) from the per-user cache
    that `vosc_mission.kernel_cache.configure()` names (without it: compiled in memory at
    every start). Call before flying: a first decision that compiles would otherwise
    take that long. part: "tracking" (the route scan and the guidance steps), "decision"
    (the cones, the search and the planner step) or "all"."""
    from vosc_mission.core.cones import relative_cones
    from vosc_mission.core.route_kernel import past_blockage_k

    if part in ("all", "tracking"):
        route = np.linspace([0.0, 0.0, 0.0], [10.0, 0.0, 0.0], 11)
        past_blockage_k(route, 0, 11, 2, np.array([[4.0, 0.0, 0.0]]), np.array([1.0]), 0.6, 2)
        tracker = Tracker(_Line(), cruise=2.0, max_accel=3.0)
        tracker.nearest(np.array([1.0, 0.1, 0.0]))
        tracker.reference(np.array([1.0, 0.1, 0.0]))
        tracker = Tracker(_Line(), cruise=2.0, max_accel=3.0, reach=0.5)  # follows a route
        tracker.nearest(np.array([1.0, 0.1, 0.0]), 0.0)
        tracker.nearest(np.array([1.0, 0.1, 0.0]), 0.02)
        tracker.reference(np.array([1.0, 0.1, 0.0]), 0.02)
        RateLimiter(5.0, 5.0)(0.0, np.array([1.0, 0.0, 0.0]), np.zeros(3))
    if part not in ("all", "decision"):
        return
    obs = Obstacles(("a", "b"), np.array([[6.0, 0.3, 0.0], [7.0, -0.4, 0.2]]),
                    np.array([[-1.0, 0.0, 0.0], [-0.5, 0.5, 0.0]]), np.array([0.5, 0.6]),
                    np.broadcast_to(np.eye(3) * 1e-3, (2, 3, 3)).copy())
    v = np.array([3.0, 0.0, 0.0])
    cones = relative_cones(np.zeros(3), v, obs, 0.2, 0.3, 1.6, 15.0, 10.0)
    avoid(v, cones, 5.0, 10.0, v_now=v, max_accel=5.0, latency=0.1)
    kp = decide_params(surprise=0.25, extra=0.5, z=1.6, horizon=10.0, sensing_range=15.0,
                       max_accel=5.0, latency=0.1, min_safe_speed=0.5, cruise=4.0,
                       sensing_limit=True, max_speed=5.0, buffer=0.3, spare=0.2, commit=0.3)
    decide(np.zeros(3), v, v, obs, 2, 15.0, kp)
    tangent_basis(cones.u, v - cones.v_obs)
    cap_intersections(cones.u[:1], cones.alpha[:1], cones.u[1:], cones.alpha[1:], 3.0)
