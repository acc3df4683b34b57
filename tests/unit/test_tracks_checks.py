"""The track parser's plain-Python number checks give exactly what the numpy checks give.

The reference below is the numpy formulation of the same rules (np.isfinite, np.allclose
with rtol 0, np.linalg.eigvalsh); the parser checks a datagram's few numbers without numpy
for speed, and must accept, refuse (with the same reason) and return the same values.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission import tracks
from vosc_mission.tracks import MAX_COV, TrackError


def _ref_vec(value, n: int, limit: float) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise TrackError("", "type")
    if not all(tracks._is_number(x) for x in value):
        raise TrackError("", "type")
    try:
        arr = np.asarray(value, dtype=float)
    except OverflowError:
        raise TrackError("", "range") from None
    if not np.all(np.isfinite(arr)):
        raise TrackError("", "non_finite")
    if np.any(np.abs(arr) > limit):
        raise TrackError("", "range")
    return arr


def _ref_cov(value, frame: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) not in (3, 6):
        raise TrackError("", "type")
    n = len(value)
    cov = np.vstack([_ref_vec(row, n, MAX_COV) for row in value])
    scale = max(1.0, float(np.abs(cov).max()))
    if not np.allclose(cov, cov.T, rtol=0.0, atol=1e-9 * scale):
        raise TrackError("", "covariance")
    cov = 0.5 * (cov + cov.T)
    if np.linalg.eigvalsh(cov).min() < -1e-9 * scale:
        raise TrackError("", "covariance")
    return tracks._cov_frame(cov, frame)


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except TrackError as exc:
        return exc.reason, None


_number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-2e8, max_value=2e8),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from([0.0, -0.0, 1e-12, -1e-12, 1e5, -1e5, 1e5 + 1e-9, True, "1", None]),
)


@settings(max_examples=400, deadline=None)
@given(st.lists(_number, min_size=2, max_size=4), st.sampled_from([1e5, 200.0, MAX_COV]))
def test_vector_checks_match_numpy(value, limit) -> None:
    got, want = _outcome(tracks._finite_vec, value, 3, "v", limit), _outcome(_ref_vec, value, 3, limit)
    assert got[0] == want[0]
    if got[0] == "ok":
        assert got[1].dtype == float and np.array_equal(got[1], want[1])


def _matrices(n: int):
    """Symmetric-ish matrices: diagonal, PSD, indefinite, barely (a)symmetric, bad entries."""
    def build(diag, off, skew, kind):
        m = np.diag(np.asarray(diag, float))
        k = 0
        for i in range(n):
            for j in range(i + 1, n):
                if kind != "diagonal":
                    m[i, j] = m[j, i] = off[k]
                    m[j, i] += skew[k]
                k += 1
        if kind == "gram":
            a = m.copy()
            m = a @ a.T
        rows = m.tolist()
        if kind == "bad":
            rows[0][0] = float("nan")
        return rows

    npairs = n * (n - 1) // 2
    return st.builds(
        build,
        st.lists(st.floats(-10.0, 1e3) | st.sampled_from([0.0, -0.0, -1e-10, 1e-10]),
                 min_size=n, max_size=n),
        st.lists(st.floats(-10.0, 10.0) | st.just(0.0), min_size=npairs, max_size=npairs),
        st.lists(st.sampled_from([0.0, 0.0, 1e-12, -5e-10, 2e-9, 1.0]),
                 min_size=npairs, max_size=npairs),
        st.sampled_from(["diagonal", "diagonal", "general", "gram", "bad"]),
    )


@settings(max_examples=400, deadline=None)
@given(st.one_of(_matrices(3), _matrices(6)), st.sampled_from(["local_enu", "local_ned"]))
def test_covariance_checks_match_numpy(rows, frame) -> None:
    got = _outcome(tracks._covariance, rows, "c", frame)
    want = _outcome(_ref_cov, rows, frame)
    assert got[0] == want[0]
    if got[0] == "ok":
        assert np.array_equal(got[1], want[1])


def test_known_covariances() -> None:
    eye = np.eye(3).tolist()
    assert np.array_equal(tracks._covariance(eye, "c", "local_enu"), np.eye(3))
    neg = [[1.0, 0.0, 0.0], [0.0, -1e-3, 0.0], [0.0, 0.0, 1.0]]
    assert _outcome(tracks._covariance, neg, "c", "local_enu")[0] == "covariance"
    indefinite = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # eigenvalues 3, -1, 1
    assert _outcome(tracks._covariance, indefinite, "c", "local_enu")[0] == "covariance"
    skew = [[1.0, 0.5, 0.0], [0.4, 1.0, 0.0], [0.0, 0.0, 1.0]]
    assert _outcome(tracks._covariance, skew, "c", "local_enu")[0] == "covariance"
