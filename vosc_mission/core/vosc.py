"""Velocity-obstacle spherical crowns (VOSC, paper Sec. II-C and III-A) and the avoidance
velocity they imply.

Velocity space, ENU, m/s; angles in rad. A cone i has apex v_obs_i (absolute velocity
space), axis u_i and half angle alpha_i; the "speed sphere" is |v| = s. Every solution
returned by `avoid` is checked against the *exact* cones (ray/sphere test with the time
horizon), so the cap-circle approximations below only generate candidates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vosc_mission.core.cones import TINY, Cones, time_to_collision

_UP = np.array([0.0, 0.0, 1.0])
_EAST = np.array([1.0, 0.0, 0.0])
BATCH_BUDGET = 12_000  # candidates x cones per collision batch (see avoid)
_INSIDE_TOL = 1e-9  # accepted cos^2(beta) - cos^2(alpha): points this close count as outside


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", x, x))


def tangent_basis(u: np.ndarray, v_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (w1, w2) perpendicular to the unit axes u (N, 3).

    w1 is the direction of v_rel's component across the axis (the plane of u and v_rel,
    w in Eq. 13). Head-on (beta = 0) or v_rel = 0 leaves it undefined: the tie-break is
    "climb" (world up projected across u), or east when u is vertical. w2 = u x w1.
    """
    u = np.asarray(u, float).reshape(-1, 3)
    v_rel = np.asarray(v_rel, float).reshape(-1, 3)
    cross = v_rel - np.einsum("ij,ij->i", v_rel, u)[:, None] * u
    n_cross = _norm(cross)
    speed = _norm(v_rel)
    up = _UP - u[:, 2:3] * u
    vertical = _norm(up) < 1e-6
    fallback = np.where(vertical[:, None], _EAST - u[:, 0:1] * u, up)
    degenerate = n_cross <= 1e-9 * np.maximum(speed, TINY) + TINY
    w1 = np.where(degenerate[:, None], fallback, cross)
    w1 = w1 / np.maximum(_norm(w1), TINY)[:, None]
    return w1, _cross(u, w1)


def speed_roots(v_obs: np.ndarray, e: np.ndarray, speed) -> tuple[np.ndarray, np.ndarray]:
    """Both roots lambda of |v_obs + lambda e| = speed for unit e (Eq. 16 and its twin).

    Returns (lam (N, 2), ok (N, 2)): column 0 is the paper's root
    -|v_O| cos g + sqrt(s^2 - |v_O|^2 sin^2 g), column 1 the smaller one; ok means real
    and positive (the point lies on the generatrix, not behind the apex).
    """
    ae = np.einsum("...i,...i->...", v_obs, e)
    disc = ae * ae - np.einsum("...i,...i->...", v_obs, v_obs) + np.asarray(speed) ** 2
    real = disc >= 0.0
    root = np.sqrt(np.where(real, disc, 0.0))
    lam = np.stack([-ae + root, -ae - root], axis=-1)
    return lam, real[..., None] & (lam > 0.0)


@dataclass(frozen=True)
class Caps:
    """The four VOSC parameters per cone (Eqs. 23-26) plus the points behind them.

    r (T,) m/s = |AM|; azimuth, elevation (T,) rad of AM; half_size (T,) rad = angle(B,A,M);
    axis (T, 3) unit AM; b_point, c_point (T, 3) m/s: where the near/far in-plane
    generatrix meets the speed sphere; ok (T,): both points exist. When not ok (obstacle
    faster than the sphere along a generatrix) the cap falls back to axis = u, half_size =
    alpha and r = 0.
    """

    r: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    half_size: np.ndarray
    axis: np.ndarray
    b_point: np.ndarray
    c_point: np.ndarray
    ok: np.ndarray


def vosc_parameters(
    v_uav: np.ndarray, v_obs: np.ndarray, u: np.ndarray, alpha: np.ndarray, speed=None
) -> Caps:
    """VOSC caps on the sphere |v| = speed (default |v_uav|) for cones (v_obs, u, alpha)."""
    v_obs = np.asarray(v_obs, float).reshape(-1, 3)
    u = np.asarray(u, float).reshape(-1, 3)
    alpha = np.asarray(alpha, float).reshape(-1)
    v_uav = np.asarray(v_uav, float).reshape(3)
    s = float(np.linalg.norm(v_uav)) if speed is None else float(speed)
    w1, _ = tangent_basis(u, v_uav - v_obs)
    ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
    e_b, e_c = ca * u + sa * w1, ca * u - sa * w1
    lam_b, ok_b = speed_roots(v_obs, e_b, s)
    lam_c, ok_c = speed_roots(v_obs, e_c, s)
    b = v_obs + lam_b[:, 0:1] * e_b
    c = v_obs + lam_c[:, 0:1] * e_c
    ok = ok_b[:, 0] & ok_c[:, 0]
    m = 0.5 * (b + c)
    r = _norm(m)
    good = ok & (r > TINY)
    axis = np.where(good[:, None], m / np.maximum(r, TINY)[:, None], u)
    cos_h = np.einsum("ij,ij->i", b, axis) / max(s, TINY)
    half = np.where(good, np.arccos(np.clip(cos_h, -1.0, 1.0)), alpha)
    r = np.where(good, r, 0.0)
    az = np.arctan2(axis[:, 1], axis[:, 0])
    el = np.arctan2(axis[:, 2], np.hypot(axis[:, 0], axis[:, 1]))
    return Caps(r, az, el, half, axis, b, c, good)


def min_deflection_single(
    v_uav: np.ndarray, v_obs: np.ndarray, u: np.ndarray, alpha: np.ndarray, speed=None
) -> tuple[np.ndarray, np.ndarray]:
    """Speed-preserving velocity on the near generatrix, per cone (Eqs. 11-17).

    Returns (v_new (T, 3) m/s, side (T,)): side +1 near generatrix (point B), -1 the far
    one (point C) when the near root does not exist, 0 when neither exists (v_new is then
    v_uav unchanged and the caller must change speed).
    """
    caps = vosc_parameters(v_uav, v_obs, u, alpha, speed)
    v_uav = np.asarray(v_uav, float).reshape(3)
    s = float(np.linalg.norm(v_uav)) if speed is None else float(speed)
    w1, _ = tangent_basis(u, v_uav - v_obs)
    ca, sa = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
    ok_b = speed_roots(v_obs, ca * u + sa * w1, s)[1][:, 0]
    ok_c = speed_roots(v_obs, ca * u - sa * w1, s)[1][:, 0]
    side = np.where(ok_b, 1, np.where(ok_c, -1, 0))
    v_new = np.where((side == 1)[:, None], caps.b_point,
                     np.where((side == -1)[:, None], caps.c_point, v_uav))
    return v_new, side


def cap_intersections(
    m1: np.ndarray, b1: np.ndarray, m2: np.ndarray, b2: np.ndarray, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """Both intersection points K of cap boundary circles (axes m, angular radii b; Eq. 27).

    m1, m2 (P, 3) unit, b1, b2 (P,) rad. Returns (K (P, 2, 3) m/s on |v| = speed,
    ok (P,)); ok is false for coaxial caps or circles that do not meet.
    """
    g = np.clip(np.einsum("ij,ij->i", m1, m2), -1.0, 1.0)
    sin2 = 1.0 - g * g
    ok = sin2 > 1e-12
    sin2 = np.where(ok, sin2, 1.0)
    cb1, cb2 = np.cos(b1), np.cos(b2)
    c1 = (cb1 - cb2 * g) / sin2
    c2 = (cb2 - cb1 * g) / sin2
    h2 = (1.0 - c1 * cb1 - c2 * cb2) / sin2
    ok &= h2 >= 0.0
    h = np.sqrt(np.where(ok, h2, 0.0))
    base = c1[:, None] * m1 + c2[:, None] * m2
    n = _cross(m1, m2)
    k = np.stack([base + h[:, None] * n, base - h[:, None] * n], axis=1)
    return speed * k, ok


@dataclass(frozen=True)
class Avoidance:
    """Result of `avoid`.

    velocity (3,) m/s; mode: "free" (desired velocity already safe), "avoid" (same speed,
    deflected), "speed" (speed changed), "brake" (no safe velocity: zero or the least bad
    one, largest time to collision), "escape" (inside an inflated radius: along the
    contact normal); threats: cones the desired velocity was in; deflection (rad) between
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


class _ConeSet:
    """Relevant cones in the form the batched tests need (all arrays over T cones).

    With `v_now` (3,) m/s the test also follows the velocity change: the vehicle keeps
    v_now for `latency` s, then ramps linearly to the candidate v at max_accel (tau =
    |v - v_now| / a_max), then flies v. A candidate is checked by (1) the exact cone from
    the current position (the paper's condition), (2) the control polygon of the ramp (a
    quadratic Bezier in the relative frame) split once, against R~, and (3) the exact
    ray/sphere test of the straight flight after it (horizon counted from now). That
    flight lies on the line through the point reached after k = latency + tau/2 at v_now,
    which is where `boundary` re-sees the cones.
    """

    def __init__(self, cones: Cones, pad: float, horizon: float,
                 v_now: np.ndarray | None = None, max_accel: float = np.inf,
                 latency: float = 0.0, spare: float = 0.0):
        d, vo = cones.d, cones.v_obs
        n = len(cones.dist)
        self.d = d
        self.v_obs = vo
        self.u = cones.u
        self.dd = cones.dist * cones.dist
        self.r2 = cones.radius * cones.radius
        self.c = self.dd - self.r2
        self.tol_dd = _INSIDE_TOL * self.dd
        self.ob_ob = (vo * vo).sum(axis=1)
        # candidates are generated on cones widened by `spare` metres (while that keeps
        # the vehicle outside) and by `pad` rad; feasibility is always checked on R~
        r_gen = np.where(cones.dist > cones.radius + 2.0 * spare, cones.radius + spare,
                         cones.radius)
        self.rg2 = r_gen * r_gen
        alpha_gen = np.arcsin(np.clip(r_gen / np.maximum(cones.dist, TINY), 0.0, 1.0))
        self.alpha_pad = np.minimum(alpha_gen + pad, 0.5 * np.pi - 1e-9)
        self.pad = pad
        self.horizon = horizon
        self.ttc = cones.ttc
        self.v_des = np.zeros(3)  # orients the generatrix angle phi: see set_desired
        self.a1 = self.a2 = self.ca = self.sa = None
        self.ramp = v_now is not None and np.isfinite(max_accel) and max_accel > 0
        # One matmul per batch: [v, 1] @ m gives g.d (and g.w), g = v - v_obs; with the
        # candidates' |v|^2 in a third column it also gives |g|^2 (see collide).
        k = 3 if self.ramp else 2
        m = np.zeros((5, k * n))
        m[:3, :n] = d.T
        m[4, :n] = -(vo * d).sum(axis=1)
        m[:3, n : 2 * n] = -2.0 * vo.T
        m[3, n : 2 * n] = 1.0
        m[4, n : 2 * n] = self.ob_ob
        if self.ramp:
            self.v_now = np.asarray(v_now, float).reshape(3)
            self.max_accel = float(max_accel)
            self.latency = float(latency)
            self.w = self.v_now - vo  # (T, 3) relative velocity before the change
            self.dw = (d * self.w).sum(axis=1)
            self.dw2 = 2.0 * self.dw
            self.ww = (self.w * self.w).sum(axis=1)
            self.ttc_w = time_to_collision(d, self.w, cones.radius)
            m[:3, 2 * n :] = self.w.T
            m[4, 2 * n :] = -(vo * self.w).sum(axis=1)
        self._m = m

    def __len__(self) -> int:
        return len(self.c)

    def straight(self, v: np.ndarray, ramp: bool = False):
        """(C, T) hit and ttc (s) of the exact cone test from the current position alone
        (the paper's condition; no velocity change) for candidates v (C, 3). A candidate
        it hits is unsafe, and its ttc bounds the full test's from above."""
        n = len(self.c)
        va = np.empty((len(v), 5))
        va[:, :3] = v
        va[:, 3] = (v * v).sum(axis=1)
        va[:, 4] = 1.0
        prod = va @ (self._m if ramp else self._m[:, : 2 * n])
        b = prod[:, :n]  # g . d
        a = prod[:, n : 2 * n]  # |g|^2
        c = self.c
        disc = b * b - a * c
        den = b + np.sqrt(np.maximum(disc, 0.0))
        hit = (b > 0.0) & (disc > self.tol_dd * a)
        if self.horizon < np.inf:
            hit &= c <= self.horizon * den
        ttc = np.where(hit, c / np.maximum(den, TINY), np.inf)
        return hit, ttc, prod

    def collide(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, T) collision within the horizon for candidates v (C, 3) and their ttc (s)."""
        hit, ttc, prod = self.straight(v, self.ramp)
        if not self.ramp:
            return hit, ttc
        n = len(self.c)
        b = prod[:, :n]  # g . d
        a = prod[:, n : 2 * n]  # |g|^2
        c = self.c
        vw = prod[:, 2 * n :]  # g . w
        dv = v - self.v_now
        s4 = np.sqrt((dv * dv).sum(axis=1))[:, None] * (0.25 / self.max_accel)  # tau/4, s
        lat = self.latency
        al = lat + s4  # (C, 1)
        k = al + s4  # lat + tau/2
        # In the relative frame the ramp is the quadratic Bezier P0 = w lat, P1 = w k,
        # P2 = P1 + g tau/2. Split once at 1/2, its control polygon is (A) the ray of w up
        # to Q1 = w (lat + tau/4), (B) the straight segment Q1 -> Q2 = w k + g tau/4
        # through the curve's midpoint (both middle legs lie on it), (D) the line from Q2
        # along g. The curve lies in the hull of that polygon, so testing the polygon is
        # safe (and much tighter than the unsplit polygon when v_now heads at the obstacle).
        near = self.ttc_w < al  # (A)
        ww = self.ww
        # (B): points Q1 + h (w + g), 0 <= h <= tau/4; |d - Q1|^2 - R~^2 = c1
        q = (self.dw + b) - al * (ww + vw)  # (d - Q1) . (w + g)
        e2 = (ww + a) + 2.0 * vw  # |w + g|^2
        c1 = c - al * (self.dw2 - al * ww)
        h = np.minimum(np.maximum(q, 0.0) / np.maximum(e2, TINY), s4)
        q2 = q + q
        near |= c1 - h * (q2 - h * e2) < 0.0
        # (D): ray along g from Q2 (the end of B): |d - Q2|^2 - R~^2 and g . (d - Q2)
        c_e = c1 - s4 * (q2 - s4 * e2)
        b_e = (b - al * vw) - s4 * (vw + a)
        disc_e = b_e * b_e - a * c_e
        t_e = k + np.maximum(c_e, 0.0) / np.maximum(b_e + np.sqrt(np.maximum(disc_e, 0.0)),
                                                    TINY)
        far = ((b_e > 0.0) & (disc_e > self.tol_dd * a) & (t_e <= self.horizon)) | (c_e <= 0)
        ttc = np.minimum(ttc, np.where(near, np.minimum(self.ttc_w, k),
                                       np.where(far, t_e, np.inf)))
        return hit | near | far, ttc

    def part(self, idx: np.ndarray) -> _ConeSet:
        """The cones at integer indices idx, for `collide` only."""
        p = object.__new__(_ConeSet)
        n = len(self.c)
        p.c, p.tol_dd, p.horizon, p.ramp = self.c[idx], self.tol_dd[idx], self.horizon, self.ramp
        k = 3 if self.ramp else 2
        p._m = self._m[:, np.concatenate([idx + j * n for j in range(k)])]
        if self.ramp:
            p.v_now, p.max_accel, p.latency = self.v_now, self.max_accel, self.latency
            p.ttc_w, p.dw, p.dw2, p.ww = self.ttc_w[idx], self.dw[idx], self.dw2[idx], self.ww[idx]
        return p

    def set_desired(self, v_des: np.ndarray) -> None:
        """Orient the generatrix angle phi of every cone by v_des (3,) m/s (see boundary)."""
        self.v_des = v_des
        self.a1, self.a2 = tangent_basis(self.u, v_des - self.v_obs)
        self.ca, self.sa = np.cos(self.alpha_pad), np.sin(self.alpha_pad)

    def boundary(self, idx: np.ndarray, phi: np.ndarray, root: np.ndarray, speed,
                 k_fixed: np.ndarray | None = None):
        """Points where generatrix phi of (padded) cone idx meets |v| = speed (C, 3), ok.

        phi is measured around the axis from w1 toward w2 (tangent_basis for v_des, so
        phi = 0 is the near generatrix of the plane of u and v_des - v_obs); root 0 is the
        paper's lambda, 1 the smaller one. With the velocity-change model the cone is then
        re-seen once from the point reached after k = latency + tau/2 s at v_now (the start
        of the candidate's straight ray, see collide), with k overshot by 30 % + 20 ms:
        the fixed-point iteration approaches from below, so this keeps the point outside.
        With `k_fixed` (C,) s the cone is seen from the point reached after exactly that
        time instead (no estimate; NaN rows keep the estimate): callers sweep k when the
        estimate is not good enough.
        """
        if self.a1 is None:
            self.set_desired(self.v_des)
        vo = self.v_obs[idx]
        vo2 = self.ob_ob[idx]
        m = np.cos(phi)[:, None] * self.a1[idx] + np.sin(phi)[:, None] * self.a2[idx]
        sgn = 1.0 - 2.0 * np.asarray(root, float)  # root 0: +, root 1: -
        s2 = np.asarray(speed, float) ** 2
        kf = None if k_fixed is None or not self.ramp else np.asarray(k_fixed, float)
        some = kf is not None and bool(np.isnan(kf).any())  # NaN rows: estimate k
        if kf is not None and not some:
            k = kf
        else:
            e = self.ca[idx][:, None] * self.u[idx] + self.sa[idx][:, None] * m
            ae = (vo * e).sum(axis=1)
            disc = ae * ae - vo2 + s2
            lam = sgn * np.sqrt(np.maximum(disc, 0.0)) - ae
            if not self.ramp:
                return vo + lam[:, None] * e, (disc >= 0.0) & (lam > 0.0)
            dv = vo + lam[:, None] * e - self.v_now
            k = (1.3 * self.latency + 0.02
                 + (0.65 / self.max_accel) * np.sqrt((dv * dv).sum(axis=1)))
            if some:
                k = np.where(np.isnan(kf), k, kf)
        dp = self.d[idx] - self.w[idx] * k[:, None]
        dist2 = (dp * dp).sum(axis=1)
        ok = dist2 > self.r2[idx]
        dist2 = np.maximum(dist2, TINY)
        u = dp / np.sqrt(dist2)[:, None]
        alpha = np.minimum(np.arcsin(np.sqrt(np.minimum(self.rg2[idx] / dist2, 1.0)))
                           + self.pad, 0.5 * np.pi - 1e-9)
        n = m - (m * u).sum(axis=1)[:, None] * u
        n_n = np.sqrt((n * n).sum(axis=1))
        e = (np.cos(alpha)[:, None] * u
             + (np.sin(alpha) / np.maximum(n_n, TINY))[:, None] * n)
        ae = (vo * e).sum(axis=1)
        disc = ae * ae - vo2 + s2
        lam = sgn * np.sqrt(np.maximum(disc, 0.0)) - ae
        return vo + lam[:, None] * e, ok & (disc >= 0.0) & (lam > 0.0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (cheaper than np.cross for small N)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na <= TINY or nb <= TINY:
        return 0.0
    return float(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0)))


def _escape(cones: Cones, inside: np.ndarray, max_speed: float) -> np.ndarray:
    """Unit-speed escape along the summed contact normals, weighted by penetration (m)."""
    depth = (cones.radius - cones.dist)[inside] + 1e-3
    n = -(depth[:, None] * cones.u[inside]).sum(axis=0)
    nn = float(np.linalg.norm(n))
    if nn <= 1e-9:  # symmetric pinch: deterministic tie-break, climb
        n, nn = _UP.copy(), 1.0
    return n * (max_speed / nn)


def avoid(
    v_des: np.ndarray,
    cones: Cones,
    max_speed: float,
    horizon: float = np.inf,
    samples: int = 12,
    pad: float = 1e-4,
    max_generators: int = 8,
    v_now: np.ndarray | None = None,
    max_accel: float = np.inf,
    latency: float = 0.0,
    buffer: float = 0.3,
    push_gain: float = 2.0,
    spare: float = 0.0,
    commit: float = 0.0,
) -> Avoidance:
    """The velocity closest to `v_des` (3,) m/s that leaves every relevant cone.

    `cones` must be computed for the same vehicle state (any velocity: the threat test
    here uses v_des). Relevant cones: in sensing range, outside the radius and reachable
    within `horizon` (s) at max_speed. Order of preference: v_des itself; same speed,
    least deflection (one threat: the paper's near-generatrix point B; two or more: the
    best of cap-circle intersections K and refined samples of the exact boundary of the
    union); other speeds (smaller, then larger, up to max_speed; closest to v_des wins);
    zero velocity; the least bad candidate (largest time to collision). Inside an
    inflated radius: escape along the contact normal at max_speed. `pad` (rad) widens the
    cones when generating boundary candidates so they are outside with a margin. With the
    current velocity `v_now` (m/s) and `max_accel` (m/s^2), a candidate must also stay
    clear while the vehicle changes to it (after `latency` s), see _ConeSet. Obstacles
    closer than R~ + `buffer` (m) first remove the approaching part of v_des and add an
    outward push of push_gain (1/s) times the intrusion, so the vehicle never parks on
    an inflated surface where every tangent is numerically a graze. Candidates are
    generated on cones widened by `spare` (m) so that the chosen velocity keeps that much
    room when it can; the safety test itself always uses R~. `commit` (rad/rad) adds
    that share of the turn away from v_now to the cost (0: pure least deflection).
    """
    v_des = np.asarray(v_des, float).reshape(3)
    if not np.all(np.isfinite(v_des)):
        v_des = np.zeros(3)
    s_des = float(np.linalg.norm(v_des))
    if s_des > max_speed:
        v_des = v_des * (max_speed / s_des)
        s_des = max_speed
    inside = cones.in_range & cones.inside
    if inside.any():
        v = _escape(cones, inside, max_speed)
        return Avoidance(v, "escape", int(inside.sum()), _angle(v_des, v), False, 0.0)
    near = cones.in_range & (cones.dist < cones.radius + buffer)
    if near.any():
        v_des = _push_out(v_des, cones, near, buffer, push_gain, max_speed)
        s_des = float(np.linalg.norm(v_des))
    if _clearly_free(v_des, cones, v_now, max_accel, latency):
        return Avoidance(v_des, "free", 0, 0.0, True, np.inf)
    reach = (cones.dist - cones.radius) <= horizon * (max_speed + _norm(cones.v_obs))
    keep = cones.in_range & reach
    rel = cones if keep.all() else cones.take(np.flatnonzero(keep))
    if len(rel) == 0:
        return Avoidance(v_des, "free", 0, 0.0, True, np.inf)
    cs = _ConeSet(rel, pad, horizon, v_now, max_accel, latency, spare)
    hit, ttc = cs.collide(v_des[None, :])
    threats = np.flatnonzero(hit[0])
    if len(threats) == 0:
        return Avoidance(v_des, "free", 0, 0.0, True, float(ttc.min()))
    n_thr = len(threats)
    cs.set_desired(v_des)
    # Work budget: candidates x cones per batch stays near BATCH_BUDGET, so hundreds of
    # cones cost fewer samples (and generators) instead of a quadratic blow-up.
    per_batch = max(48, BATCH_BUDGET // max(len(cs), 1))
    max_generators = int(min(max_generators, max(2, per_batch // 12)))
    samples = int(min(samples, max(6, per_batch // (2 * max_generators))))
    gen = _generators(cs, threats, max_generators)
    u0, vo0 = cs.u[gen[0]], cs.v_obs[gen[0]]
    srch = _Search(cs, u0, vo0, max_speed)
    s_now = 0.0 if v_now is None else float(np.linalg.norm(v_now))

    def cost_of(v: np.ndarray) -> np.ndarray:
        """Deflection cost, plus `commit` x the turn away from the current velocity, so
        that symmetric traps (two equally good sides) do not make the choice flip-flop."""
        c = _cost(v, v_des, s_des)
        if commit > 0.0 and s_now > 0.2:
            n = _norm(v)
            cosn = (v @ v_now) / np.maximum(n * s_now, TINY)
            c = c + commit * np.where(n > 1e-9, np.arccos(np.minimum(np.maximum(cosn, -1.0),
                                                                     1.0)), 0.5 * np.pi)
        return c

    def done(v: np.ndarray, mode: str, ttc_v: float) -> Avoidance:
        return Avoidance(v, mode, n_thr, _angle(v_des, v), True, float(ttc_v), srch.n)

    def least_bad() -> Avoidance:
        v, ttc_v = srch.least_bad()
        return Avoidance(v, "brake", n_thr, _angle(v_des, v), False, ttc_v, srch.n)

    # 0. Contact during the reaction latency is certain under the model: no candidate can
    #    be safe, so only look for the least bad among a few (stop, dodges, slower v_des).
    if cs.ramp and bool((cs.ttc_w[threats] < cs.latency).any()):
        few = [np.zeros((1, 3)), _evasive(cs, gen[0], max_speed)]
        if s_des > 1e-6:
            few.append(np.outer(np.array([0.5, 1.0]), v_des))
        cand = np.vstack(few)
        free, worst = srch.evaluate(cand)
        if free.any():
            best = int(np.argmin(np.where(free, cost_of(cand), np.inf)))
            return done(cand[best], "brake" if not cand[best].any() else "avoid", worst[best])
        return least_bad()
    # 1. One threat: the paper's point B (same speed, near generatrix).
    if s_des > 1e-6 and n_thr == 1:
        vb, okb = cs.boundary(threats[:1], np.zeros(1), np.zeros(1, int), s_des)
        if okb[0]:
            free, worst = srch.evaluate(vb)
            if free[0]:
                return done(vb[0], "avoid", worst[0])
    # 2. Everything else in one batch, chosen in order of preference (class): same speed
    #    (1: `samples` generatrices of every generator's exact boundary and the cap-circle
    #    intersections K, Eq. 27; 2: the same generatrices with a sweep of the
    #    velocity-change time k), then other speeds (4: samples at 0.75, 0.5, 0.25 of the
    #    speed and half way to / at max speed, standing still, eight dodges, v_des scaled).
    rows = _Rows()
    if s_des > 1e-6:
        g1, p1, r1 = _sample_grid(cs, gen, samples, s_des)
        rows.add(1, g1, p1, r1, s_des)
        if cs.ramp:
            tau_max = (s_des + s_now) / cs.max_accel
            ks = np.repeat(cs.latency + 0.5 * tau_max * np.array([0.5, 1.0]), len(g1))
            rows.add(2, np.tile(g1, 2), np.tile(p1, 2), np.tile(r1, 2), s_des, ks)
        speeds = np.concatenate([np.array([0.75, 0.5, 0.25]) * s_des,
                                 s_des + (max_speed - s_des) * np.array([0.5, 1.0])])
    else:
        speeds = max_speed * np.array([0.25, 0.5, 0.75, 1.0])
    speeds = np.array(sorted({float(x) for x in speeds if x > 1e-3
                              and x <= max_speed + 1e-12 and abs(x - s_des) > 1e-6}))
    n_g = int(min(4, len(gen), max(1, per_batch // (len(speeds) * 8 + 1))))
    n_s = int(max(4, min(8, per_batch // max(1, len(speeds) * n_g))))
    g4, p4, r4 = _sample_grid(cs, gen[:n_g], n_s, float(speeds.max(initial=s_des)))
    rows.add(4, np.repeat(g4, len(speeds)), np.repeat(p4, len(speeds)),
             np.repeat(r4, len(speeds)), np.tile(speeds, len(g4)))
    cand, meta = rows.candidates(cs)
    extra = [np.zeros((1, 3)), _evasive(cs, gen[0], max_speed)]
    if s_des > 1e-6:
        extra.append(np.outer(speeds / s_des, v_des))
        vk = _cap_candidates(cs, gen, s_des, v_des)
        if len(vk):
            extra.append(vk)
    extra = np.vstack(extra)
    cls_extra = np.full(len(extra), 4)
    if s_des > 1e-6 and len(vk):
        cls_extra[-len(vk):] = 1
    cand = np.vstack([cand, extra])
    cls = np.concatenate([meta.cls, cls_extra])
    free, worst = srch.evaluate(cand)
    cost = np.where(free, cost_of(cand), np.inf) if free.any() else None
    step = 2.0 * np.pi / samples

    def refine(i: int, kk: float | None) -> Avoidance:
        """The best sample i on a 9-point finer grid of its generatrix angle."""
        v_best, ttc_best, c_best = cand[i], float(worst[i]), float(cost[i])
        kf = None if kk is None else np.full(9, kk)
        vf, okf = cs.boundary(np.repeat(meta.idx[i], 9), meta.phi[i] + np.linspace(-step, step, 9),
                              np.repeat(meta.root[i], 9), s_des, k_fixed=kf)
        vf = vf[okf]
        if len(vf):
            ff, wf = srch.evaluate(vf)
            if ff.any():
                cf = np.where(ff, cost_of(vf), np.inf)
                j = int(np.argmin(cf))
                if cf[j] < c_best:
                    v_best, ttc_best = vf[j], float(wf[j])
        return done(v_best, "avoid", ttc_best)

    n_rows = len(meta.cls)
    for c in (1, 2):
        if cost is not None and (free & (cls == c)).any():
            i = int(np.argmin(np.where(cls == c, cost, np.inf)))
            if i >= n_rows:  # a cap intersection K
                return done(cand[i], "avoid", worst[i])
            return refine(i, None if c == 1 else float(meta.k[i]))
    # 3. Same speed, once more with the cones that block the candidates nearest v_des.
    if s_des > 1e-6 and len(gen) < max_generators:
        near = []
        for c in (1, 2):
            sel = np.flatnonzero(cls == c)
            near.append(sel[np.argsort(_norm(cand[sel] - v_des), kind="stable")[:8]])
        near = np.concatenate(near)
        new = np.zeros(0, int)
        if len(near):
            blockers = srch.hits(near).any(axis=0)
            blockers[gen] = False
            new = np.flatnonzero(blockers)
        if len(new):
            urgent = new[np.argsort(cs.ttc[new], kind="stable")][: max_generators - len(gen)]
            g5, p5, r5 = _sample_grid(cs, urgent, samples, s_des)
            more = _Rows()
            more.add(1, g5, p5, r5, s_des)
            c5, m5 = more.candidates(cs)
            vk = (_cap_candidates(cs, np.concatenate([gen, urgent]), s_des, v_des)
                  if len(gen) < 5 else np.zeros((0, 3)))
            c5 = np.vstack([c5, vk])
            if len(c5):
                f5, w5 = srch.evaluate(c5)
                if f5.any():
                    cost = np.where(f5, cost_of(c5), np.inf)
                    i = int(np.argmin(cost))
                    if i >= len(m5.cls):
                        return done(c5[i], "avoid", w5[i])
                    cand, worst, meta = c5, w5, m5
                    return refine(i, None)
    # 4. Other speeds (closest to v_des wins), standing still, dodges.
    if cost is not None and (free & (cls == 4)).any():
        i = int(np.argmin(np.where(cls == 4, cost, np.inf)))
        mode = "brake" if float(np.linalg.norm(cand[i])) == 0.0 else "speed"
        return done(cand[i], mode, worst[i])
    # 5. Nothing safe: the least bad candidate seen (largest time to collision).
    return least_bad()


class _Rows:
    """Boundary sample rows (cone index, phi, root, speed, fixed k or NaN, class) of one
    batch, turned into candidates by a single `_ConeSet.boundary` call."""

    def __init__(self) -> None:
        self.parts: list[tuple] = []

    def add(self, cls: int, idx, phi, root, speed, k=None) -> None:
        n = len(idx)
        self.parts.append((np.full(n, cls), idx, phi, root, np.broadcast_to(speed, (n,)),
                           np.full(n, np.nan) if k is None else k))

    def candidates(self, cs: _ConeSet):
        """(velocities (C, 3) m/s, meta with idx, phi, root, k, cls per kept row)."""
        cols = [np.concatenate(c) for c in zip(*self.parts, strict=True)]
        cls, idx, phi, root, speed, k = cols
        idx = idx.astype(int)
        fixed = ~np.isnan(k)
        v, ok = cs.boundary(idx, phi, root, speed, k_fixed=k if fixed.any() else None)
        keep = np.flatnonzero(ok)
        meta = _Meta(idx[keep], phi[keep], root[keep].astype(int), k[keep], cls[keep])
        return v[keep], meta


@dataclass(frozen=True)
class _Meta:
    idx: np.ndarray
    phi: np.ndarray
    root: np.ndarray
    k: np.ndarray
    cls: np.ndarray


CASCADE = 8  # cones tested first against every candidate (see _Search)


class _Search:
    """Candidate evaluation for one `avoid` call, and the least-bad candidate seen.

    With many cones the test is cascaded: every candidate first meets the CASCADE cones
    with the smallest lower bound on their reported time to collision, L = (2/3)(|d| -
    R~) / max(|w|, s + |v_obs|) (s: the batch's largest candidate speed; no part of the
    ramp polygon reaches a cone earlier, see collide); only the candidates these leave
    free meet the rest. A candidate blocked by the first ones is unsafe whatever the rest
    say, and its time to collision is exact once it is <= L of every other cone; the
    least-bad choice (largest time to collision) evaluates the rest only for the best
    bounds until the best is exact (branch and bound), and only against the cones whose
    L is below the largest of those bounds (the others cannot lower any of them; in the
    benchmark's blocked scenes ~22 of 248 cones at 256 obstacles, ~5 of 56 at 64), so
    the answer is the same as with the full test.
    """

    def __init__(self, cs: _ConeSet, u0: np.ndarray, vo0: np.ndarray, max_speed: float):
        self.cs, self.u0, self.vo0 = cs, u0, vo0
        self.n = 0
        self.pool: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.first = None
        self._last_v, self._last_h = np.zeros((0, 3)), None
        if len(cs) > 2 * CASCADE:
            gap = np.sqrt(cs.dd) - np.sqrt(cs.r2)
            vo = np.sqrt(cs.ob_ob)
            wsp = np.sqrt(cs.ww) if cs.ramp else np.zeros(len(cs))
            order = np.argsort(gap / np.maximum(wsp, max_speed + vo), kind="stable")
            first, rest = order[:CASCADE], order[CASCADE:]
            self.first, self._rest = cs.part(first), None
            self.rest_idx = rest
            self.gap_r, self.vo_r, self.wsp_r = gap[rest], vo[rest], wsp[rest]

    @property
    def rest(self) -> _ConeSet:
        """The cones after the first CASCADE (built on first use: blocked batches may
        never need all of them)."""
        if self._rest is None:
            self._rest = self.cs.part(self.rest_idx)
        return self._rest

    def hits(self, rows: np.ndarray) -> np.ndarray:
        """(R, T) full collision matrix of rows `rows` of the last evaluated batch."""
        if self._last_h is not None:
            return self._last_h[rows]
        return self.cs.collide(self._last_v[rows])[0]

    def evaluate(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(free (C,), time to collision (C,) s: exact where free) for candidates v (C, 3)."""
        self.n += len(v)
        self._last_v, self._last_h = v, None
        if self.first is None:
            h, t = self.cs.collide(v)
            free, worst, exact = ~h.any(axis=1), t.min(axis=1), np.ones(len(v), bool)
            self._last_h = h
        else:
            h, t = self.first.collide(v)
            free, worst = ~h.any(axis=1), t.min(axis=1)
            s = math.sqrt(float((v * v).sum(axis=1).max(initial=0.0)))
            bound = (2.0 / 3.0) * float(np.min(self.gap_r / np.maximum(self.wsp_r,
                                                                        s + self.vo_r)))
            exact = worst <= bound
            idx = np.flatnonzero(free)
            if len(idx):
                hr, tr = self.rest.collide(v[idx])
                free[idx] = ~hr.any(axis=1)
                worst[idx] = np.minimum(worst[idx], tr.min(axis=1))
                exact[idx] = True
        self.pool.append((v, worst.copy(), exact, self._score(v, worst)))
        return free, worst

    def _complete(self, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Exact time to collision (C,) s of candidates v (C, 3) blocked by the first cones
        with times w (C,) s there: only the other cones whose lower bound L (see above)
        is below max(w) can lower any of them."""
        s = math.sqrt(float((v * v).sum(axis=1).max(initial=0.0)))
        low = (2.0 / 3.0) * self.gap_r / np.maximum(self.wsp_r, s + self.vo_r)
        sel = np.flatnonzero(low < w.max())
        if len(sel) == len(low):
            return np.minimum(w, self.rest.collide(v)[1].min(axis=1))
        if len(sel):
            part = self.cs.part(self.rest_idx[sel]) if self._rest is None else self._rest.part(sel)
            return np.minimum(w, part.collide(v)[1].min(axis=1))
        return w

    def _score(self, v: np.ndarray, worst: np.ndarray) -> np.ndarray:
        """Largest time to collision, then the smallest closing speed on the most urgent
        threat (an unavoidable contact)."""
        return np.minimum(worst, 1e3) - 0.1 * ((v - self.vo0) @ self.u0)

    def least_bad(self) -> tuple[np.ndarray, float]:
        """(velocity (3,), its time to collision s) of the best score seen (zeros, 0 if none)."""
        if not self.pool:
            return np.zeros(3), 0.0
        v = np.vstack([p[0] for p in self.pool])
        worst = np.concatenate([p[1] for p in self.pool])
        exact = np.concatenate([p[2] for p in self.pool])
        score = np.concatenate([p[3] for p in self.pool])
        while True:
            i = int(np.argmax(score))
            if exact[i]:
                return v[i], float(worst[i])
            open_ = np.flatnonzero(~exact)
            top = open_[np.argsort(-score[open_], kind="stable")[:16]]
            worst[top] = self._complete(v[top], worst[top])
            exact[top] = True
            score[top] = self._score(v[top], worst[top])


_R = math.sqrt(0.5)
_DODGE = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0],
                   [0.0, 0.0, -1.0], [-_R, _R, 0.0], [-_R, -_R, 0.0], [-_R, 0.0, _R]])


def _evasive(cs: _ConeSet, i: int, speed: float) -> np.ndarray:
    """Dodges from cone i at `speed` (8, 3): straight back, sideways (4) and back-sideways
    (in the basis u, w1, w2 of cone i, see set_desired)."""
    return (speed * _DODGE) @ np.stack([cs.u[i], cs.a1[i], cs.a2[i]])


def _sample_grid(cs: _ConeSet, gen: np.ndarray, samples: int, speed: float):
    """(cone index, phi, root) rows: `samples` generatrices per generator; the second root
    only for cones whose apex lies outside the speed sphere (|v_obs| > speed)."""
    k = np.arange(samples) * (2.0 * np.pi / samples)
    g_idx = np.repeat(gen, samples)
    phi = np.tile(k, len(gen))
    fast = gen[cs.ob_ob[gen] > speed * speed]
    if len(fast) == 0:
        return g_idx, phi, np.zeros(len(g_idx), int)
    g2 = np.repeat(fast, samples)
    return (np.concatenate([g_idx, g2]), np.concatenate([phi, np.tile(k, len(fast))]),
            np.concatenate([np.zeros(len(g_idx), int), np.ones(len(g2), int)]))


def _cost(v: np.ndarray, v_des: np.ndarray, s_des: float) -> np.ndarray:
    """Deflection (rad) from v_des plus half the relative speed change, per row of v (C, 3).

    At equal speed this orders like |v - v_des| (the paper's least deflection); across
    speeds it does not let "slower" win just because a slow vector is short (for a
    needed deflection beyond 90 deg |v - v_des| always prefers crawling).
    """
    if s_des <= 1e-6:
        return _norm(v)
    n = _norm(v)
    cosang = (v @ v_des) / np.maximum(n * s_des, TINY)
    ang = np.arccos(np.minimum(np.maximum(cosang, -1.0), 1.0))
    ang = np.where(n > 1e-9, ang, 0.5 * np.pi)  # standing still: as bad as turning 90 deg
    return ang + 0.5 * np.abs(n - s_des) / s_des


def _clearly_free(v_des, cones: Cones, v_now, max_accel, latency) -> bool:
    """Cheap sufficient test that v_des passes every check of _ConeSet.collide.

    The straight ray of v_des (relative to each obstacle) passes at distance d_ca from the
    centre; the velocity change shifts its start by at most |v_now - v_obs| * k, k =
    latency + tau/2. If d_ca minus that shift exceeds R~ everywhere, no test can fail.
    """
    if len(cones.dist) == 0:
        return True
    vr = v_des - cones.v_obs
    b = np.einsum("ij,ij->i", vr, cones.d)
    a = np.einsum("ij,ij->i", vr, vr)
    dd = cones.dist * cones.dist
    d_ca2 = np.where(b > 0.0, dd - b * b / np.maximum(a, TINY), dd)
    if v_now is None or not np.isfinite(max_accel):
        return bool(np.all(d_ca2 > cones.radius * cones.radius))
    dv = v_des - np.asarray(v_now, float)
    k = latency + 0.5 * math.sqrt(float(dv @ dv)) / max_accel
    w = v_now - cones.v_obs
    reach = cones.radius + k * np.sqrt(np.einsum("ij,ij->i", w, w))
    return bool(np.all(d_ca2 > reach * reach))


def _push_out(v_des, cones: Cones, near, buffer, gain, max_speed) -> np.ndarray:
    """v_des slid onto the tangent planes of near obstacles, plus an outward push (m/s).

    The approaching part of v_des is removed and the speed kept by scaling the tangential
    rest (head-on: the tangent_basis tie-break, climb), so a vehicle heading straight at a
    static sphere slides around it instead of parking in front of it.
    """
    u = cones.u[near]
    vo = cones.v_obs[near]
    speed = float(np.linalg.norm(v_des))
    closing = np.einsum("ij,ij->i", v_des - vo, u)
    v = v_des - (np.maximum(closing, 0.0)[:, None] * u).sum(axis=0)
    if speed > 1e-6 and (closing > 0.0).any():
        n = float(np.linalg.norm(v))
        if n < 0.2 * speed:
            w1, _ = tangent_basis(u[closing > 0.0][:1], (v_des - vo[closing > 0.0][:1]))
            v = v + 0.2 * speed * w1[0]
            n = float(np.linalg.norm(v))
        v = v * (speed / max(n, 1e-9))
        back = np.einsum("ij,ij->i", v - vo, u)  # rescaling must not re-add approach
        v = v - (np.maximum(back, 0.0)[:, None] * u).sum(axis=0)
    push = gain * (cones.radius[near] + buffer - cones.dist[near])
    v = v - (np.maximum(push, 0.0)[:, None] * u).sum(axis=0)
    n = float(np.linalg.norm(v))
    return v * (max_speed / n) if n > max_speed else v


def _generators(cs: _ConeSet, threats: np.ndarray, limit: int) -> np.ndarray:
    """Cones whose boundaries generate candidates: the threats, most urgent first."""
    order = np.argsort(cs.ttc[threats], kind="stable")
    return threats[order][:limit]


_PAIRS = {n: np.triu_indices(n, 1) for n in range(2, 6)}


def _cap_candidates(cs: _ConeSet, gen: np.ndarray, s: float, v_des: np.ndarray) -> np.ndarray:
    """Intersections K (Eq. 27) of the cap circles of overlapping caps of the (at most 5)
    most urgent generators, (P*2, 3). The caps are those of vosc_parameters(v_des, ...,
    alpha_pad, speed=s), computed from the cone set's bases (set_desired)."""
    gen = gen[:5]
    g = len(gen)
    if g < 2:
        return np.zeros((0, 3))
    u, w1, vo = cs.u[gen], cs.a1[gen], cs.v_obs[gen]
    ca, sa = cs.ca[gen][:, None], cs.sa[gen][:, None]
    e = np.concatenate([ca * u + sa * w1, ca * u - sa * w1])  # near (B), far (C) generatrix
    vo2 = np.concatenate([vo, vo])
    ae = (vo2 * e).sum(axis=1)
    disc = ae * ae - np.concatenate([cs.ob_ob[gen]] * 2) + s * s
    lam = np.sqrt(np.maximum(disc, 0.0)) - ae
    ok = (disc >= 0.0) & (lam > 0.0)
    pts = vo2 + lam[:, None] * e
    m = 0.5 * (pts[:g] + pts[g:])
    r = _norm(m)
    good = ok[:g] & ok[g:] & (r > TINY)
    axis = m / np.maximum(r, TINY)[:, None]
    half = np.arccos(np.clip((pts[:g] * axis).sum(axis=1) / max(s, TINY), -1.0, 1.0))
    i, j = _PAIRS[g]
    good = good[i] & good[j]
    cosg = (axis[i] * axis[j]).sum(axis=1)
    good &= cosg > np.cos(half[i] + half[j])  # caps overlap
    i, j = i[good], j[good]
    if len(i) == 0:
        return np.zeros((0, 3))
    k, ok = cap_intersections(axis[i], half[i], axis[j], half[j], s)
    return k[ok].reshape(-1, 3)
