"""Obstacle tracking: a constant-velocity Kalman filter and a bounded track table.

Pure: every time (s) is an argument, in whatever clock the caller stamps tracks with
(the service uses UNIX time). State per track: [x, y, z, vx, vy, vz] in ENU (m, m/s).
The model matrices are built here (filterpy's `kinematic_kf(dim=3, order=1)` builds a
measurement matrix that sums x+y+z, see docs/tracks.md), and filterpy runs the update.
Storage is a fixed set of slots held in numpy arrays, so propagating every track to the
planning time is one vectorised expression and memory is bounded by `capacity`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from filterpy.kalman import KalmanFilter

from vosc_mission.core.types import Obstacles

_I3 = np.eye(3)
_AXES = np.arange(3)
_POS, _VEL = _AXES, _AXES + 3  # fancy indices of the diagonals of the 3x3 blocks

# ingest() outcomes (the service counts them)
NEW = "new"
UPDATED = "updated"
OUT_OF_ORDER = "out_of_order"  # stamp not newer than the track's last one: dropped
EVICTED = "evicted"  # table full: the farthest (or stalest) track made room for this one
TABLE_FULL = "table_full"  # table full and this track is the farthest: dropped


def transition_matrix(dt: float) -> np.ndarray:
    """F (6x6) of the constant-velocity model over dt seconds: p' = p + v dt, v' = v.
    (kron([[1, dt], [0, 1]], I3), filled in place: the same numbers, a tenth of the time.)"""
    F = np.eye(6)
    F[_POS, _VEL] = dt
    return F


def measurement_matrix() -> np.ndarray:
    """H (3x6): a detection measures the position only, one axis per row."""
    return np.kron(np.array([[1.0, 0.0]]), _I3)


def process_noise(dt: float, accel_psd: float) -> np.ndarray:
    """Q (6x6) for continuous white-noise acceleration of spectral density accel_psd (m^2/s^3).

    Additive over time (Q(a) propagated plus Q(b) equals Q(a+b)), so tracks can be
    propagated to any planning time in one step. (accel_psd * kron(block, I3), filled in
    place: the same numbers.)
    """
    Q = np.zeros((6, 6))
    Q[_POS, _POS] = accel_psd * (dt**3 / 3.0)
    Q[_POS, _VEL] = Q[_VEL, _POS] = accel_psd * (dt**2 / 2.0)
    Q[_VEL, _VEL] = accel_psd * dt
    return Q


def make_cv_filter(meas_std: float, vel_std: float, accel_psd: float) -> KalmanFilter:
    """A filterpy KalmanFilter for one 3D constant-velocity target.

    meas_std: m, default position measurement noise (per axis); vel_std: m/s, prior
    velocity uncertainty of a new track; accel_psd: m^2/s^3, process noise density.
    """
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = transition_matrix(0.0)
    kf.H = measurement_matrix()
    kf.R = meas_std**2 * _I3
    kf.Q = process_noise(0.0, accel_psd)
    kf.P = np.diag([meas_std**2] * 3 + [vel_std**2] * 3)
    return kf


class Observation(Protocol):
    """What the table needs from a track message (vosc_mission.tracks.Track fits)."""

    id: str
    stamp: float  # s
    position: np.ndarray  # (3,) m ENU
    radius: float  # m
    velocity: np.ndarray | None  # (3,) m/s ENU, None = estimate it
    covariance: np.ndarray | None  # (3,3) or (6,6), None = defaults


@dataclass(frozen=True)
class TrackingParams:
    """Tuning of the track table. Units in the names' comments."""

    capacity: int = 64  # tracks held at most (bounded memory)
    max_age: float = 1.0  # s, a track not updated for this long is dropped
    meas_std: float = 0.2  # m, position noise of a detection without covariance
    vel_std: float = 3.0  # m/s, velocity prior of a new track without velocity
    vel_meas_std: float = 0.3  # m/s, noise of a reported velocity without covariance
    accel_psd: float = 1.0  # m^2/s^3, white-noise acceleration density of targets


class TrackTable:
    """Bounded table of obstacle tracks, fed with observations, read as Obstacles."""

    def __init__(self, params: TrackingParams | None = None) -> None:
        self.params = params or TrackingParams()
        n = self.params.capacity
        if n < 1:
            raise ValueError("capacity must be at least 1")
        self._kf = make_cv_filter(self.params.meas_std, self.params.vel_std, self.params.accel_psd)
        # ids never dropped when stale: parked where last seen, at rest (a fleet's peers: a
        # peer whose service ended, or went silent, hovers there under PX4's Hold)
        self.parked_ids: frozenset[str] = frozenset()
        self._x = np.zeros((n, 6))
        self._P = np.zeros((n, 6, 6))
        self._stamp = np.full(n, -np.inf)
        self._radius = np.zeros(n)
        self._active = np.zeros(n, dtype=bool)
        self._updates = np.zeros(n, dtype=np.int64)
        self._ids: list[str | None] = [None] * n
        self._slot: dict[str, int] = {}
        # the live tracks gathered for obstacles(): ids and state blocks, None once stale
        self._live: tuple | None = None
        self.reference: np.ndarray | None = None  # (3,) m, e.g. the vehicle: far tracks go first

    def set_reference(self, point: np.ndarray | None) -> None:
        """When the table is full, the track farthest from `point` (m, ENU) gives way."""
        self.reference = None if point is None else np.asarray(point, float).reshape(3)

    def __len__(self) -> int:
        return len(self._slot)

    # ---- writing ------------------------------------------------------------------
    def ingest(self, obs: Observation) -> str:
        """Take one observation in. Returns NEW, UPDATED, OUT_OF_ORDER, EVICTED or TABLE_FULL."""
        slot = self._slot.get(obs.id)
        if slot is not None:
            if not obs.stamp > self._stamp[slot]:
                return OUT_OF_ORDER
            self._update(slot, obs)
            return UPDATED
        outcome = NEW
        if len(self._slot) >= self.params.capacity:
            if self.reference is not None and np.all(np.isfinite(self.reference)):
                dist = np.where(self._active, np.linalg.norm(self._x[:, :3] - self.reference, axis=1), -np.inf)
                slot = int(np.argmax(dist))
                if float(np.linalg.norm(np.asarray(obs.position, float) - self.reference)) >= dist[slot]:
                    return TABLE_FULL  # a newcomer farther than every track held: not worth a slot
            else:
                slot = int(np.argmin(np.where(self._active, self._stamp, np.inf)))
            self._free(slot)
            outcome = EVICTED
        else:
            slot = int(np.flatnonzero(~self._active)[0])
        self._ids[slot] = obs.id
        self._slot[obs.id] = slot
        self._active[slot] = True
        self._updates[slot] = 0
        self._init(slot, obs)
        return outcome

    def _init(self, slot: int, obs: Observation) -> None:
        p = self.params
        pos = np.asarray(obs.position, float)
        if obs.velocity is not None:
            self._set_direct(slot, obs)
            return
        self._x[slot] = np.concatenate([pos, np.zeros(3)])
        P = np.diag([p.meas_std**2] * 3 + [p.vel_std**2] * 3)
        if obs.covariance is not None:
            P[:3, :3] = np.asarray(obs.covariance, float)[:3, :3]
        self._P[slot] = P
        self._stamp[slot] = obs.stamp
        self._radius[slot] = obs.radius
        self._updates[slot] = 1
        self._live = None

    def _set_direct(self, slot: int, obs: Observation) -> None:
        """A reported velocity (already estimated by the sender) replaces the state."""
        p = self.params
        self._x[slot, :3] = obs.position
        self._x[slot, 3:] = obs.velocity
        P = np.diag([p.meas_std**2] * 3 + [p.vel_meas_std**2] * 3)
        if obs.covariance is not None:
            cov = np.asarray(obs.covariance, float)
            if cov.shape == (6, 6):
                P = cov.copy()
            else:
                P[:3, :3] = cov
        self._P[slot] = P
        self._stamp[slot] = obs.stamp
        self._radius[slot] = obs.radius
        self._updates[slot] += 1
        self._live = None

    def _update(self, slot: int, obs: Observation) -> None:
        if obs.velocity is not None:
            self._set_direct(slot, obs)
            return
        p = self.params
        dt = float(obs.stamp - self._stamp[slot])
        kf = self._kf
        kf.x = self._x[slot].reshape(6, 1).copy()
        kf.P = self._P[slot].copy()
        kf.predict(F=transition_matrix(dt), Q=process_noise(dt, p.accel_psd))
        R = p.meas_std**2 * _I3
        if obs.covariance is not None:
            R = np.asarray(obs.covariance, float)[:3, :3]
            R = R + 1e-9 * _I3  # a zero covariance must not make S singular
        kf.update(np.asarray(obs.position, float).reshape(3, 1), R=R)
        self._x[slot] = kf.x.ravel()
        self._P[slot] = 0.5 * (kf.P + kf.P.T)
        self._stamp[slot] = obs.stamp
        self._radius[slot] = obs.radius
        self._updates[slot] += 1
        self._live = None

    def _free(self, slot: int) -> None:
        tid = self._ids[slot]
        if tid is not None:
            del self._slot[tid]
        self._ids[slot] = None
        self._active[slot] = False
        self._stamp[slot] = -np.inf
        self._live = None

    def prune(self, t: float) -> int:
        """Drop tracks whose last observation is older than max_age at time t (s); a parked id
        instead stays at its last observed position with zero velocity, as of t. Returns the
        number dropped."""
        stale = np.flatnonzero(self._active & (t - self._stamp > self.params.max_age))
        dropped = 0
        for slot in stale:
            if self._ids[slot] in self.parked_ids:
                self._x[slot, 3:] = 0.0
                self._P[slot, :3, 3:] = self._P[slot, 3:, :3] = 0.0
                self._stamp[slot] = t
                self._live = None
                continue
            self._free(int(slot))
            dropped += 1
        return dropped

    def clear(self) -> None:
        for slot in np.flatnonzero(self._active):
            self._free(int(slot))

    # ---- reading ------------------------------------------------------------------
    def state(self, track_id: str) -> tuple[np.ndarray, np.ndarray, float] | None:
        """(x (6,), P (6,6), stamp) of one track as last updated, or None."""
        slot = self._slot.get(track_id)
        if slot is None:
            return None
        return self._x[slot].copy(), self._P[slot].copy(), float(self._stamp[slot])

    def obstacles(self, t: float) -> Obstacles:
        """Every live track propagated to time t (s), as one Obstacles batch.

        Stale tracks are pruned first. covariance = propagated track position covariance
        (the vehicle's own position uncertainty is added by its user: Obstacles.with_own_covariance).
        """
        self.prune(t)
        live = self._live
        if live is None:  # gathered once per change of the table, not once per call
            idx = np.flatnonzero(self._active)
            x, P = self._x[idx], self._P[idx]
            live = self._live = (
                tuple(self._ids[i] for i in idx), x[:, :3], x[:, 3:], P[:, :3, :3],
                P[:, :3, 3:] + P[:, 3:, :3], P[:, 3:, 3:], self._stamp[idx], self._radius[idx])
        ids, xp, xv, Ppp, Pcross, Pvv, stamp, radius = live
        if len(ids) == 0:
            return Obstacles.empty()
        dt = np.maximum(t - stamp, 0.0)
        pos = xp + xv * dt[:, None]
        d1 = dt[:, None, None]
        cov = Ppp + d1 * Pcross + d1**2 * Pvv + self.params.accel_psd * d1**3 / 3.0 * _I3
        return Obstacles(ids, pos, xv.copy(), radius.copy(), cov)
