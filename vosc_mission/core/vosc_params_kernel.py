"""What every VOSC kernel shares: the parameter record, the vehicle's motion, the named
constants of the search, the columns of the packed cone table and 3-vector helpers.

Velocity space ENU, m/s; distances m; times s; angles rad. Records are typed tuples
(numba passes them by value): build them with `search_params` / `Motion` so every field
keeps its type (a field given as int instead of float would compile a new signature).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# Kernels keep the GIL (no nogil): a call lasts microseconds, and releasing it would let the MAVSDK
# threads take it, so getting it back could cost up to a switch interval (1 ms).
from vosc_mission.core.kernel_jit import kernel

TINY = 1e-12  # m or m/s: below this a length counts as zero (same as core.cones.TINY)
INSIDE_TOL = 1e-9  # accepted cos^2(beta) - cos^2(alpha): this close counts as outside
HALF_PI = 0.5 * math.pi
COS_CAP, SIN_CAP = math.cos(HALF_PI - 1e-9), math.sin(HALF_PI - 1e-9)  # half angle cap

# The search budget's defaults (`core.vosc.SearchBudget` holds them per planner).
SAMPLES = 12  # generatrices sampled per cone
MAX_GENERATORS = 8  # cones whose boundaries generate candidates (the most urgent)
BATCH_BUDGET = 12_000  # candidates x cones per batch: fewer samples for many cones
CASCADE = 8  # cones tested first against every candidate (see collision_kernel.exact_ttc)
MIN_BATCH = 48  # candidates per batch at least, however many cones
CAP_GENERATORS = 5  # cap-circle intersections (Eq. 27) among this many generators at most
NEAREST_BLOCKED = 8  # candidates nearest v_des whose blockers generate once more
REFINE_POINTS = 9  # the finer grid of phi around the best boundary sample

# Re-seeing the cone after the velocity change (candidates_kernel.boundary): the vehicle is
# taken at RESEE_LATENCY x latency + RESEE_S + RESEE_RAMP x |v - v_now| / max_accel, i.e.
# latency + tau/2 overshot by 30 % plus 20 ms (tau = |v - v_now| / max_accel).
RESEE_LATENCY, RESEE_S, RESEE_RAMP = 1.3, 0.02, 0.65
# Least-bad score (s): MISS_WEIGHT (s/m) x the closest approach to the most urgent obstacle
# (m, up to its R~), plus the time to collision (capped at SCORE_TTC_CAP s), minus
# CLOSING_WEIGHT (s^2/m) x the closing speed on that obstacle (m/s): a metre more of miss
# distance is worth two seconds more before contact, and an unavoidable contact is the
# gentlest.
MISS_WEIGHT, SCORE_TTC_CAP, CLOSING_WEIGHT = 2.0, 1e3, 0.1
SLOW = 1e-6  # m/s: a desired speed below this is "no speed" (no same-speed candidates)
TURN_MIN_SPEED = 0.2  # m/s: below this the turn away from v_now costs nothing (commit)
PUSH_MIN_SHARE = 0.2  # push-out: a tangent slide shorter than this share of |v_des| is
#                       widened sideways to it
ESCAPE_PAD = 1e-3  # m added to each penetration depth of the escape normal
OTHER_SPEEDS = (0.75, 0.5, 0.25)  # shares of |v_des| tried in the other-speeds class
FASTER = (0.5, 1.0)  # and these shares of the way from |v_des| to max_speed
STILL_SPEEDS = (0.25, 0.5, 0.75, 1.0)  # shares of max_speed tried when v_des is zero
CERTAIN_SHARES = (0.5, 1.0)  # shares of v_des among the few candidates of a certain contact
SWEEP_SHARES = (0.5, 1.0)  # velocity-change times k = latency + tau_max / 2 x these

# Modes returned by the search.
FREE, AVOID, SPEED, BRAKE, ESCAPE = 0, 1, 2, 3, 4

# Columns of the packed cone table `cs` (T, NCOL), one row per relevant cone; the ones the
# collision test reads come first (2-3 cache lines).
D0, MVD, VO0, OO, C, TOL = 0, 3, 4, 7, 8, 9  # d, -(v_obs.d), v_obs, |v_obs|^2, |d|^2-R~^2
W0, MVW, TTCW, WW, DW, DW2 = 10, 13, 14, 15, 16, 17  # w = v_now - v_obs and its terms
U0, A10, A20 = 18, 21, 24  # cone axis u, generatrix basis a1, a2 (cones_kernel.set_desired)
DD, R2, RG2, TTC, CA, SA = 27, 28, 29, 30, 31, 32  # CA, SA: cos, sin padded half angle
NCOL = 33

_R = math.sqrt(0.5)
# The dodges (cone frame u, a1, a2): back, sideways (4), back-sideways (3).
DODGE = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0],
                  [0.0, 0.0, -1.0], [-_R, _R, 0.0], [-_R, -_R, 0.0], [-_R, 0.0, _R]])


class SearchParams(NamedTuple):
    """The constants of one planner's VOSC decisions (`core.vosc.avoid` documents each).

    Search: max_speed (m/s), horizon (s), pad (rad), buffer (m), push_gain (1/s),
    spare (m), commit (rad/rad), latency (s), max_accel (m/s^2); budget: samples,
    max_generators, cascade, batch_budget. `decide` only: surprise (s), extra = body
    radius + margin (m), z (risk quantile), sensing_range (m), floor and cruise (m/s, the
    sensing-limited speed lies in [floor, cruise]), cap (cap the reference at it).
    Autopilot box (m/s; inf = none): max_up, max_down (vertical), max_xy (horizontal): every
    velocity is tested and chosen as the autopilot will fly it, scaled into the box with
    its direction kept (PX4's MPC_Z_VEL_MAX_UP / _DN, MPC_XY_VEL_MAX).
    """

    max_speed: float
    horizon: float
    pad: float
    buffer: float
    push_gain: float
    spare: float
    commit: float
    latency: float
    max_accel: float
    samples: int
    max_generators: int
    cascade: int
    batch_budget: int
    surprise: float
    extra: float
    z: float
    sensing_range: float
    floor: float
    cruise: float
    cap: bool
    max_up: float
    max_down: float
    max_xy: float


def search_params(*, max_speed: float, horizon: float, pad: float, buffer: float,
                  push_gain: float, spare: float, commit: float, latency: float,
                  max_accel: float, samples: int = SAMPLES,
                  max_generators: int = MAX_GENERATORS, cascade: int = CASCADE,
                  batch_budget: int = BATCH_BUDGET, surprise: float = 0.0,
                  extra: float = 0.0, z: float = 0.0, sensing_range: float = math.inf,
                  floor: float = 0.0, cruise: float = 0.0, cap: bool = False,
                  max_up: float = math.inf, max_down: float = math.inf,
                  max_xy: float = math.inf) -> SearchParams:
    """A SearchParams with every field of its type (float, int, bool)."""
    return SearchParams(float(max_speed), float(horizon), float(pad), float(buffer),
                        float(push_gain), float(spare), float(commit), float(latency),
                        float(max_accel), int(samples), int(max_generators), int(cascade),
                        int(batch_budget), float(surprise), float(extra), float(z),
                        float(sensing_range), float(floor), float(cruise), bool(cap),
                        float(max_up), float(max_down), float(max_xy))


class Motion(NamedTuple):
    """The vehicle's velocity the search starts from: ramp (the velocity-change model is
    on: v_now known and max_accel finite), v_now (3,) m/s and its norm s_now (m/s)."""

    ramp: bool
    v_now: np.ndarray
    s_now: float


@kernel
def dot3(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def norm3(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@kernel
def row_norms(v):
    """|v_i| (C,) of the rows of v (C, 3)."""
    n = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        n[i] = math.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
    return n


@kernel
def angle3(a, b) -> float:
    """Angle (rad) between a and b (3,); 0 when either is zero."""
    na, nb = norm3(a), norm3(b)
    if na <= TINY or nb <= TINY:
        return 0.0
    return math.acos(min(max(dot3(a, b) / (na * nb), -1.0), 1.0))


@kernel
def stable_order(x):
    """argsort of x, stable (ties keep their order)."""
    return np.argsort(x, kind="mergesort")


@kernel
def column(cs, rows, col):
    """cs[rows, col] (R,)."""
    out = np.empty(rows.shape[0])
    for q in range(rows.shape[0]):
        out[q] = cs[rows[q], col]
    return out
