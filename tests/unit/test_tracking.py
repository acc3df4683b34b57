"""Constant-velocity Kalman filter and the bounded track table (core/tracking.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core import tracking
from vosc_mission.core.tracking import TrackingParams, TrackTable
from vosc_mission.tracks import Track


def _det(tid: str, t: float, pos, vel=None, cov=None, radius: float = 0.5) -> Track:
    return Track(tid, t, np.asarray(pos, float), radius, None if vel is None else np.asarray(vel, float), cov)


def test_measurement_matrix_selects_each_axis_not_the_kinematic_kf_sum() -> None:
    H = tracking.measurement_matrix()
    assert H.shape == (3, 6)
    np.testing.assert_array_equal(H, np.hstack([np.eye(3), np.zeros((3, 3))]))
    # filterpy's kinematic_kf(dim=3, order=1) H sums x+y+z: ours measures (x, y, z) itself.
    state = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(H @ state, [1.0, 2.0, 3.0])


def test_transition_matrix_moves_position_by_velocity() -> None:
    F = tracking.transition_matrix(0.5)
    state = np.array([1.0, 2.0, 3.0, 2.0, -4.0, 1.0])
    np.testing.assert_allclose(F @ state, [2.0, 0.0, 3.5, 2.0, -4.0, 1.0])


def test_process_noise_is_additive_over_time() -> None:
    q = 0.7
    a, b = 0.3, 0.45
    Qa = tracking.process_noise(a, q)
    Fb = tracking.transition_matrix(b)
    composed = Fb @ Qa @ Fb.T + tracking.process_noise(b, q)
    np.testing.assert_allclose(composed, tracking.process_noise(a + b, q), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(tracking.process_noise(0.2, q)) >= -1e-12)


def test_filter_converges_to_true_velocity_and_covariance_shrinks() -> None:
    rng = np.random.default_rng(7)
    v_true = np.array([1.5, -0.8, 0.4])
    p0 = np.array([10.0, 5.0, 3.0])
    table = TrackTable(TrackingParams(meas_std=0.1, accel_psd=0.05, max_age=5.0))
    vel_var = []
    for k in range(100):  # 5 s at 20 Hz
        t = 100.0 + 0.05 * k
        z = p0 + v_true * (t - 100.0) + rng.normal(0.0, 0.1, 3)
        table.ingest(_det("a", t, z))
        _, P, _ = table.state("a")
        vel_var.append(np.trace(P[3:, 3:]))
    x, P, _ = table.state("a")
    np.testing.assert_allclose(x[3:], v_true, atol=0.15)
    assert vel_var[-1] < 0.05 * vel_var[0]
    assert vel_var[-1] < vel_var[10] < vel_var[1]
    obs = table.obstacles(100.0 + 0.05 * 99)
    np.testing.assert_allclose(obs.velocity[0], v_true, atol=0.15)
    assert obs.covariance is not None and obs.covariance.shape == (1, 3, 3)


def test_propagation_to_planning_time_and_covariance_growth() -> None:
    table = TrackTable(TrackingParams(max_age=2.0))
    table.ingest(_det("b", 10.0, [0, 0, 5], vel=[2.0, 0.0, -1.0]))
    now = table.obstacles(10.0)
    later = table.obstacles(10.5)
    np.testing.assert_allclose(later.position[0], [1.0, 0.0, 4.5])
    np.testing.assert_allclose(later.velocity[0], [2.0, 0.0, -1.0])
    assert np.all(np.diag(later.covariance[0]) > np.diag(now.covariance[0]))


def test_stale_tracks_age_out() -> None:
    table = TrackTable(TrackingParams(max_age=1.0))
    table.ingest(_det("old", 0.0, [0, 0, 0]))
    table.ingest(_det("new", 0.8, [1, 0, 0]))
    assert table.obstacles(0.9).ids == ("old", "new")
    assert table.obstacles(1.5).ids == ("new",)
    assert len(table) == 1
    assert len(table.obstacles(3.0)) == 0
    assert table.state("old") is None


def test_a_parked_id_stays_where_last_seen_at_rest_when_stale() -> None:
    """A fleet's peer whose states stop: kept at its last observed position, velocity zero
    (it hovers there under PX4's Hold), while other stale tracks still age out."""
    table = TrackTable(TrackingParams(max_age=1.0))
    table.parked_ids = frozenset({"peer"})
    table.ingest(_det("peer", 0.0, [2, 0, 1], vel=[1, 0, 0]))
    table.ingest(_det("other", 0.0, [5, 0, 1], vel=[1, 0, 0]))
    ob = table.obstacles(5.0)
    assert ob.ids == ("peer",)
    np.testing.assert_allclose(ob.position[0], [2, 0, 1])
    np.testing.assert_allclose(ob.velocity[0], 0.0)
    np.testing.assert_allclose(table.obstacles(60.0).position[0], [2, 0, 1])  # for good
    # its states resume: the parked track follows them again
    table.ingest(_det("peer", 61.0, [3, 0, 1], vel=[0, 1, 0],
                      cov=np.diag([0.01, 0.01, 0.01, 0.01, 0.01, 0.01])))
    ob = table.obstacles(61.0)
    np.testing.assert_allclose(ob.position[0], [3, 0, 1], atol=0.05)


def test_out_of_order_and_duplicate_stamps_are_refused() -> None:
    table = TrackTable()
    assert table.ingest(_det("a", 5.0, [0, 0, 0])) == tracking.NEW
    assert table.ingest(_det("a", 5.1, [0.1, 0, 0])) == tracking.UPDATED
    assert table.ingest(_det("a", 5.1, [9, 9, 9])) == tracking.OUT_OF_ORDER
    assert table.ingest(_det("a", 4.0, [9, 9, 9])) == tracking.OUT_OF_ORDER
    x, _, stamp = table.state("a")
    assert stamp == 5.1 and x[0] < 1.0


def test_capacity_is_bounded_and_evicts_the_stalest() -> None:
    table = TrackTable(TrackingParams(capacity=4, max_age=100.0))
    for k in range(4):
        assert table.ingest(_det(f"t{k}", 1.0 + k, [k, 0, 0])) == tracking.NEW
    table.ingest(_det("t0", 10.0, [0, 0, 0]))  # t0 is fresh again; t1 is now the stalest
    assert table.ingest(_det("intruder", 11.0, [5, 5, 5])) == tracking.EVICTED
    ids = set(table.obstacles(11.0).ids)
    assert ids == {"t0", "t2", "t3", "intruder"}
    for k in range(1000):  # id churn cannot grow the table
        table.ingest(_det(f"churn{k}", 20.0 + k, [0, 0, 0]))
    assert len(table) == 4 and len(table._slot) == 4


def test_with_a_reference_far_tracks_give_way_and_cannot_evict_near_ones() -> None:
    table = TrackTable(TrackingParams(capacity=4, max_age=1000.0))
    table.set_reference(np.zeros(3))
    table.ingest(_det("near", 1.0, [2, 0, 0]))
    for k in range(3):
        table.ingest(_det(f"mid{k}", 1.0, [10 + k, 0, 0]))
    for k in range(500):  # a churn of far ids, newer than everything held
        assert table.ingest(_det(f"far{k}", 2.0 + k, [900, 900, 50])) == tracking.TABLE_FULL
    assert table.ingest(_det("closer", 600.0, [5, 0, 0])) == tracking.EVICTED  # mid2 goes
    assert set(table.obstacles(600.0).ids) == {"near", "mid0", "mid1", "closer"}


def test_reported_velocity_with_full_covariance_is_taken_as_is() -> None:
    cov = np.diag([0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    table = TrackTable()
    table.ingest(_det("v", 1.0, [1, 2, 3], vel=[0.5, 0.0, 0.0], cov=cov))
    x, P, _ = table.state("v")
    np.testing.assert_allclose(x, [1, 2, 3, 0.5, 0, 0])
    np.testing.assert_allclose(P, cov)


def test_detection_covariance_is_the_measurement_noise() -> None:
    tight, loose = TrackTable(), TrackTable()
    for table, s in ((tight, 0.01), (loose, 1.0)):
        for k in range(5):
            table.ingest(_det("a", 1.0 + 0.1 * k, [0.1 * k, 0, 0], cov=s * np.eye(3)))
    assert np.trace(tight.state("a")[1][:3, :3]) < np.trace(loose.state("a")[1][:3, :3])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["a", "b", "c", "d", "e"]),
            st.floats(0.0, 10.0),
            st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3),
            st.booleans(),
        ),
        max_size=60,
    ),
    st.floats(0.0, 12.0),
)
def test_table_output_is_finite_and_psd_for_any_sequence(seq, t_query) -> None:
    table = TrackTable(TrackingParams(capacity=3, max_age=3.0))
    for tid, t, pos, with_vel in seq:
        table.ingest(_det(tid, t, pos, vel=[1.0, 0.0, 0.0] if with_vel else None))
    obs = table.obstacles(t_query)
    assert len(obs) <= 3
    assert np.all(np.isfinite(obs.position)) and np.all(np.isfinite(obs.velocity))
    if len(obs):
        assert np.all(np.linalg.eigvalsh(obs.covariance) > -1e-9)


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError):
        TrackTable(TrackingParams(capacity=0))


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(0.0, 10.0))
def test_model_matrices_are_the_kronecker_products(dt: float, q: float) -> None:
    """F and Q are filled in place; they equal the textbook Kronecker forms bit for bit."""
    eye = np.eye(3)
    F = np.kron(np.array([[1.0, dt], [0.0, 1.0]]), eye)
    Q = q * np.kron(np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]]), eye)
    assert np.array_equal(tracking.transition_matrix(dt), F)
    assert np.array_equal(tracking.process_noise(dt, q), Q)


def _predicted(table: TrackTable, tid: str, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The documented prediction of one track to t, from its stored state (reference)."""
    x, P, stamp = table.state(tid)
    dt = max(t - stamp, 0.0)
    q = table.params.accel_psd
    cov = (P[:3, :3] + dt * (P[:3, 3:] + P[3:, :3]) + dt**2 * P[3:, 3:]
           + q * np.float64(dt) ** 3 / 3.0 * np.eye(3))
    return x[:3] + x[3:] * dt, cov


_steps = st.lists(st.tuples(st.sampled_from(["a", "b", "c", "d"]), st.floats(0.0, 0.6),
                            st.booleans(), st.floats(-5.0, 5.0), st.sampled_from([0, 1, 1, 2])),
                  min_size=1, max_size=40)


@settings(max_examples=150, deadline=None)
@given(_steps, st.integers(1, 3))
def test_prediction_between_updates_is_the_stored_state_propagated(steps, capacity) -> None:
    """obstacles(t) gathers the live tracks once per change of the table: after any mix of
    new tracks, updates, evictions, prunes and reads it is still every live track's own
    state propagated to t (the reference formula above), and nothing else."""
    table = TrackTable(TrackingParams(capacity=capacity, max_age=1.0, meas_std=0.1))
    table.parked_ids = frozenset({"d"})
    t = 100.0
    for tid, gap, with_vel, x, read in steps:
        t += gap
        table.ingest(_det(tid, t, [x, 1.0, 2.0], [0.5, 0.0, 0.0] if with_vel else None,
                          np.eye(3) * 0.01 if not with_vel else None))
        reads = ((), (t, t + 0.05), (t, t + 0.05, t + 1.5))[read]  # t + 1.5 prunes, parks "d"
        for when in reads:
            obs = table.obstacles(when)
            assert len(obs) == len(table) and set(obs.ids) == set(table._slot)
            for k, oid in enumerate(obs.ids):
                pos, cov = _predicted(table, oid, when)
                np.testing.assert_allclose(obs.position[k], pos, rtol=0, atol=1e-12)
                np.testing.assert_allclose(obs.covariance[k], cov, rtol=1e-12, atol=1e-15)
                x, _, _ = table.state(oid)
                assert np.array_equal(obs.velocity[k], x[3:])
