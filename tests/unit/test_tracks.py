"""Track feed v1: encoder/decoder round trip and hostile datagrams (vosc_mission/tracks.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core.frames import ned_to_enu
from vosc_mission.tracks import (
    MAX_DATAGRAM,
    MAX_TRACKS,
    REASONS,
    Track,
    TrackError,
    decode_message,
    encode_message,
)

STAMP = 1_765_530_000.0


def _msg(tracks=None, **top) -> bytes:
    msg = {"v": 1, "frame": "local_enu", "stamp": STAMP, "tracks": tracks or []}
    msg.update(top)
    return json.dumps(msg).encode()


def _one(**fields) -> dict:
    item = {"id": "o1", "position": [1.0, 2.0, 3.0], "radius": 0.5}
    item.update(fields)
    return item


def _reason(data: bytes) -> str:
    with pytest.raises(TrackError) as info:
        decode_message(data)
    assert info.value.reason in REASONS
    assert "\n" not in str(info.value)
    return info.value.reason


def test_round_trip_enu_and_ned_frames() -> None:
    cov6 = np.diag([0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    cov6[0, 1] = cov6[1, 0] = 0.05
    tracks = [
        Track("a", STAMP - 0.01, np.array([1.0, 2.0, 3.0]), 0.4, np.array([0.5, -1.0, 0.2]), cov6),
        Track("b", STAMP, np.array([-4.0, 0.0, 10.0]), 1.0),
    ]
    for frame in ("local_enu", "local_ned"):
        out = decode_message(encode_message(tracks, STAMP, frame))
        assert [t.id for t in out] == ["a", "b"]
        np.testing.assert_allclose(out[0].position, tracks[0].position)
        np.testing.assert_allclose(out[0].velocity, tracks[0].velocity)
        np.testing.assert_allclose(out[0].covariance, cov6)
        assert out[1].velocity is None and out[1].covariance is None
        assert out[0].stamp == STAMP - 0.01


def test_ned_message_is_converted_to_enu() -> None:
    data = _msg([_one(position=[10.0, 3.0, -5.0], velocity=[1.0, 2.0, 0.5])], frame="local_ned")
    (tr,) = decode_message(data)
    # NED (north 10, east 3, down -5) is ENU (east 3, north 10, up 5).
    np.testing.assert_allclose(tr.position, [3.0, 10.0, 5.0])
    np.testing.assert_allclose(tr.velocity, [2.0, 1.0, -0.5])
    np.testing.assert_allclose(tr.position, ned_to_enu(np.array([10.0, 3.0, -5.0])))


def test_ned_covariance_is_rotated() -> None:
    cov = [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 9.0]]  # north 4, east 1, down 9
    (tr,) = decode_message(_msg([_one(covariance=cov)], frame="local_ned"))
    np.testing.assert_allclose(np.diag(tr.covariance), [1.0, 4.0, 9.0])


def test_track_stamp_defaults_to_message_stamp_and_integer_ids() -> None:
    (tr,) = decode_message(_msg([_one(id=42)]))
    assert tr.id == "42" and tr.stamp == STAMP


def test_empty_track_list_is_a_valid_heartbeat() -> None:
    assert decode_message(_msg([])) == []


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "json"),
        (b"\xff\xfe\x00", "json"),
        (b"{not json", "json"),
        (b"[1, 2, 3]", "json"),
        (b"null", "json"),
        (b"[" * 5000 + b"]" * 5000, "json"),
        (b'{"v": 1, "frame": "local_enu", "stamp": ' + b"9" * 5000 + b', "tracks": []}', "json"),
        (_msg(v=2), "version"),
        (_msg(v=True), "version"),
        (_msg(v="1"), "version"),
        (_msg(frame="global"), "frame"),
        (_msg(frame=["local_enu"]), "frame"),
        (_msg(stamp="now"), "type"),
        (_msg(stamp=-1.0), "range"),
        (_msg(tracks={"id": "x"}), "type"),
        (_msg(color="red"), "unknown_key"),
        (_msg([_one(postion=[1, 2, 3])]), "unknown_key"),
        (_msg([_one(id="")]), "id"),
        (_msg([_one(id="x" * 65)]), "id"),
        (_msg([_one(id="a\nb")]), "id"),
        (_msg([_one(id=None)]), "id"),
        (_msg([_one(id=True)]), "id"),
        (_msg([_one(id=1.5)]), "id"),
        (_msg([_one(position=[1, 2])]), "type"),
        (_msg([_one(position="1,2,3")]), "type"),
        (_msg([_one(position=[1, "2", 3])]), "type"),
        (_msg([_one(position=[1, True, 3])]), "type"),
        (_msg([_one(position=[1e6, 0, 0])]), "range"),
        (_msg([_one(position=[10**400, 0, 0])]), "range"),
        (_msg([_one(velocity=[500.0, 0, 0])]), "range"),
        (_msg([_one(radius=0.0)]), "range"),
        (_msg([_one(radius=-1.0)]), "range"),
        (_msg([_one(radius=1e9)]), "range"),
        (_msg([_one(radius="big")]), "type"),
        (_msg([_one(covariance=[[1, 0], [0, 1]])]), "type"),
        (_msg([_one(covariance=[[1, 2, 0], [0, 1, 0], [0, 0, 1]])]), "covariance"),
        (_msg([_one(covariance=[[-1, 0, 0], [0, 1, 0], [0, 0, 1]])]), "covariance"),
        (_msg([_one(covariance=np.eye(6).tolist())]), "covariance"),  # 6x6 without velocity
        (_msg([_one(), "not a track"]), "type"),
        (_msg([_one(id=f"t{k}") for k in range(MAX_TRACKS + 1)]), "too_many"),
    ],
)
def test_malformed_datagrams_are_refused_with_a_reason(data: bytes, reason: str) -> None:
    assert _reason(data) == reason


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_are_refused(literal: str) -> None:
    for field in ("position", "velocity"):
        text = _msg([_one(**{field: [0.0, 0.0, 0.0]})]).decode()
        text = text.replace("[0.0, 0.0, 0.0]", f"[0.0, {literal}, 0.0]")
        assert _reason(text.encode()) == "non_finite"
    text = _msg([_one(radius=0.5)]).decode().replace("0.5", literal)
    assert _reason(text.encode()) == "non_finite"
    text = _msg([]).decode().replace(str(STAMP), literal)
    assert _reason(text.encode()) == "non_finite"


def test_huge_datagram_is_refused_before_parsing() -> None:
    data = b" " * (MAX_DATAGRAM + 1)
    assert _reason(data) == "oversize"


def test_extension_keys_are_ignored() -> None:
    (tr,) = decode_message(_msg([_one(**{"x-class": "bird"})], **{"x-sensor": "cam0"}))
    assert tr.id == "o1"


def test_one_bad_track_refuses_the_whole_message() -> None:
    assert _reason(_msg([_one(), _one(id="o2", radius=-1)])) == "range"


def test_encoder_refuses_unknown_frame_and_nan() -> None:
    with pytest.raises(ValueError):
        encode_message([], STAMP, frame="map")
    with pytest.raises(ValueError):
        encode_message([Track("a", STAMP, np.array([np.nan, 0, 0]), 1.0)], STAMP)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_escape_as_other_exceptions(data: bytes) -> None:
    try:
        decode_message(data)
    except TrackError as exc:
        assert exc.reason in REASONS


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["id", "stamp", "position", "velocity", "radius", "covariance", "zz"]),
        _json,
        max_size=6,
    )
)
def test_mutated_tracks_are_valid_or_refused(item: dict) -> None:
    data = json.dumps({"v": 1, "frame": "local_enu", "stamp": STAMP, "tracks": [item]}).encode()
    try:
        out = decode_message(data)
    except TrackError as exc:
        assert exc.reason in REASONS
        return
    (tr,) = out
    assert np.all(np.isfinite(tr.position)) and tr.radius > 0
