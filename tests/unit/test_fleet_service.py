"""A fleet vehicle's service: its role in the fleet mission, its planner (peers through the
reciprocal transform, as in the simulator), its link in the shared frame, the publication
of its state as track feed v1, and the fleet on the mock."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest

from vosc_mission.core.frames import enu_to_ned
from vosc_mission.core.types import Obstacles
from vosc_mission.fleet.mission import load_fleet
from vosc_mission.fleet.planner import CooperativeVoscPlanner, PeerTrackPlanner
from vosc_mission.fleet.reciprocity import concat, cooperative_view
from vosc_mission.fleet.service import SharedFrameLink, pick_vehicle, role_planner
from vosc_mission.mission import MissionError
from vosc_mission.service.app import ServiceInputError, fly_mission
from vosc_mission.service.share import StateSharer, parse_share_url, state_track
from vosc_mission.tracks import decode_message, encode_message
from vosc_mission.vehicle.link import VehicleState

ROOT = Path(__file__).resolve().parents[2]
SWAP_4 = ROOT / "missions" / "fleet_swap_4.yaml"
SINGLE = ROOT / "tests" / "data" / "fly_e2e.yaml"


def _state(p_ned, v_ned, t_pos: float, cov=None) -> VehicleState:
    return VehicleState(np.array(p_ned, float), np.array(v_ned, float), t_pos, True, True,
                        "OFFBOARD", True, True, True, cov)


# ---- the role ---------------------------------------------------------------------------
def test_pick_vehicle_gives_its_own_mission_and_the_others_as_peers() -> None:
    fleet = load_fleet(SWAP_4)
    role = pick_vehicle(fleet, "c")
    assert role.peer_ids == ("a", "b", "d")
    np.testing.assert_array_equal(role.mission.start, [-20, 0, 10])
    assert role.share == fleet.share and role.body_radius == 0.3


def test_an_unknown_vehicle_names_the_file_and_the_ids() -> None:
    with pytest.raises(MissionError) as err:
        pick_vehicle(load_fleet(SWAP_4), "e")
    line = str(err.value)
    assert "fleet_swap_4.yaml" in line and "'e'" in line and "a, b, c, d" in line
    assert "\n" not in line


@pytest.mark.parametrize(("path", "options", "words"), [
    (SWAP_4, {}, ("fleet_swap_4.yaml", "a, b, c, d", "--vehicle")),
    (SINGLE, {"vehicle": "a"}, ("fly_e2e.yaml", "--vehicle", "single-vehicle")),
    (SINGLE, {"share": ("udp://127.0.0.1:5000",)}, ("fly_e2e.yaml", "--share")),
    (SWAP_4, {"vehicle": "a", "share": ("udp://127.0.0.1:0",)}, ("--share", "port 0")),
    (SWAP_4, {"vehicle": "a", "share": ("tcp://127.0.0.1:9",)}, ("--share", "udp://")),
])
def test_fleet_options_that_do_not_fit_the_file_are_one_line_errors(
        tmp_path: Path, path: Path, options: dict, words: tuple[str, ...]) -> None:
    with pytest.raises(ServiceInputError) as err:
        fly_mission(path, log_dir=tmp_path / "log", **options)
    line = str(err.value)
    assert all(w in line for w in words) and "\n" not in line, line
    assert not (tmp_path / "log").exists()  # refused before anything was started


def test_parse_share_url_keeps_host_and_port() -> None:
    assert parse_share_url("udp://127.0.0.1:14641") == ("127.0.0.1", 14641)
    assert parse_share_url("udp://[::1]:9") == ("::1", 9)


# ---- the planner ------------------------------------------------------------------------
def _head_on_pair():
    """Vehicle a at the origin flying north at 4 m/s, peer b 8 m ahead flying south, and
    an obstacle far to the side."""
    fleet = load_fleet(SWAP_4)
    role = pick_vehicle(fleet, "a")
    m = role.mission
    p, v = np.array([0.0, -4.0, 10.0]), np.array([0.0, 4.0, 0.0])
    peer = Obstacles(("b",), np.array([[0.0, 4.0, 10.0]]), np.array([[0.0, -4.0, 0.0]]),
                     np.array([0.3]))
    other = Obstacles(("o",), np.array([[12.0, -4.0, 10.0]]), np.zeros((1, 3)),
                      np.array([1.0]))
    return role, m, p, v, peer, other


def test_peer_tracks_reach_the_planner_as_in_the_fleet_simulator() -> None:
    role, m, p, v, peer, other = _head_on_pair()
    service = role_planner("vosc", m, role)
    assert isinstance(service, PeerTrackPlanner)
    simulated = CooperativeVoscPlanner(m.route, m.vehicle, m.planner, m.waypoints,
                                       role.peer_ids)
    got = service.plan(0.0, p, v, concat(peer, other))  # peers first: reordered inside
    want = simulated.plan(0.0, p, v, concat(other, cooperative_view(p, v, peer, role.share)))
    np.testing.assert_allclose(got.velocity, want.velocity, atol=1e-12)
    assert got.mode == want.mode == "avoid"
    # the right-hand rule: a turns to its right (east, flying north); without it the
    # core's tie-break climbs
    assert got.velocity[0] > 0.01 and abs(got.velocity[2]) < 1e-9


def test_an_obstacle_that_is_no_peer_is_not_transformed() -> None:
    role, m, p, v, peer, _ = _head_on_pair()
    stranger = Obstacles(("x",), peer.position, peer.velocity, peer.radius)
    plain = role_planner("vosc", m, role).plan(0.0, p, v, stranger)
    cooperative = role_planner("vosc", m, role).plan(0.0, p, v, peer)
    # the same sphere on the same course: closing at 8 m/s, a plain obstacle leaves no
    # velocity outside its cone (brake); as a peer that takes half, a turn does
    assert plain.mode == "brake" and cooperative.mode == "avoid", (plain, cooperative)


# ---- the shared frame -------------------------------------------------------------------
class _Link:
    def __init__(self, st: VehicleState) -> None:
        self.st = st
        self.sent = []

    def state(self) -> VehicleState:
        return self.st

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        return self.st

    def set_velocity_ned(self, *args, **kw) -> None:
        self.sent.append(args)


def test_shared_frame_link_moves_positions_by_the_origin_only() -> None:
    import asyncio

    cov = np.diag([0.01, 0.02, 0.03])
    inner = _Link(_state([1.0, 2.0, -3.0], [0.5, -0.5, 0.1], 7.0, cov))
    link = SharedFrameLink(inner, np.array([10.0, -20.0, 0.0]))  # ENU
    st = link.state()
    np.testing.assert_allclose(st.position_ned, [1.0 - 20.0, 2.0 + 10.0, -3.0])
    np.testing.assert_array_equal(st.velocity_ned, inner.st.velocity_ned)
    assert st.position_covariance_ned is cov and st.position_time == 7.0
    ready = asyncio.run(link.wait_ready(1.0))
    np.testing.assert_allclose(ready.position_ned, st.position_ned)
    link.set_velocity_ned(1.0, 2.0, 3.0, 0.0)  # commands pass unchanged
    assert inner.sent == [(1.0, 2.0, 3.0, 0.0)]


# ---- the publication --------------------------------------------------------------------
def test_state_track_is_the_own_state_in_enu_stamped_when_measured() -> None:
    cov_ned = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.002], [0.0, 0.002, 0.25]])
    st = _state(enu_to_ned(np.array([3.0, 4.0, 10.0])), enu_to_ned(np.array([1.0, -2.0, 0.5])),
                100.0, cov_ned)
    tr = state_track("a", 0.3, st, mono_now=100.25, unix_now=5000.0)
    assert tr is not None and tr.id == "a" and tr.radius == 0.3
    np.testing.assert_allclose(tr.position, [3.0, 4.0, 10.0])
    np.testing.assert_allclose(tr.velocity, [1.0, -2.0, 0.5])
    assert tr.stamp == pytest.approx(4999.75)
    # ENU: east variance is NED's second, up's is down's, the east-north term stays
    np.testing.assert_allclose(np.diag(tr.covariance), [0.09, 0.04, 0.25])
    assert tr.covariance[0, 1] == pytest.approx(0.01)
    assert tr.covariance[1, 2] == pytest.approx(0.0) and tr.covariance[0, 2] == pytest.approx(-0.002)
    # the project's one parser takes it back unchanged
    (back,) = decode_message(encode_message([tr], tr.stamp))
    np.testing.assert_allclose(back.position, tr.position)
    np.testing.assert_allclose(back.velocity, tr.velocity)
    np.testing.assert_allclose(back.covariance, tr.covariance)


def test_state_track_without_a_position_is_none_and_without_covariance_has_none() -> None:
    assert state_track("a", 0.3, _state([np.nan] * 3, [0, 0, 0], -np.inf), 1.0, 1.0) is None
    tr = state_track("a", 0.3, _state([0, 0, -5], [0, 0, 0], 1.0), 1.0, 1.0)
    assert tr is not None and tr.covariance is None


def test_sharer_publishes_at_most_its_rate_and_only_new_positions() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.setblocking(False)
        clock = {"t": 0.0}
        sharer = StateSharer("a", 0.3, [rx.getsockname()],
                             lambda: _state([0, 0, -5], [1, 0, 0], clock["t"]), rate_hz=20.0)
        try:
            for k in range(50):  # one second of setpoints at 50 Hz, a new position each
                clock["t"] = k * 0.02
                sharer.after_send(k * 0.02)
            assert sharer.counters["sent"] == 17  # every third send: 0, 0.06, ..., 0.96 s
            assert sharer.publish(0.98)  # the position of 0.98 s was not sent yet
            assert not sharer.publish(0.99)  # nothing newer than the last one sent
            got = []
            while True:
                try:
                    got.append(decode_message(rx.recv(65536)))
                except BlockingIOError:
                    break
        finally:
            sharer.close()
    assert len(got) == 18 and all(m[0].id == "a" for m in got)
    stamps = [m[0].stamp for m in got]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


# ---- the fleet on the mock --------------------------------------------------------------
def test_fleet_mock_places_every_vehicle_below_its_start_on_one_world_clock() -> None:
    from vosc_mission.vehicle.mock.config import MockConfig
    from vosc_mission.vehicle.mock.fleet import FleetMock, make_mock

    mock = make_mock(MockConfig(mission=SWAP_4, plant="ideal"))
    assert isinstance(mock, FleetMock)
    fleet = load_fleet(SWAP_4)
    assert tuple(mock.vehicles) == fleet.ids
    for v in fleet.vehicles:  # one shared origin: NED of the start's east, north, ground
        start = v.mission.start
        np.testing.assert_allclose(mock.vehicles[v.id].model.position,
                                   enu_to_ned(np.array([start[0], start[1], 0.0])))
    assert mock.world_time(10.0) is None  # nobody in offboard yet: the world stands still
    mock.vehicles["c"].model.offboard_started_at = 4.0
    mock.vehicles["a"].model.offboard_started_at = 3.0
    assert mock.world_time(10.0) == 7.0
    assert mock.vehicles["d"].world_time(10.0) == 7.0  # every vehicle's perception too


def test_fleet_mock_with_home_origins_reports_local_positions_from_each_home() -> None:
    from vosc_mission.vehicle.mock.config import MockConfig
    from vosc_mission.vehicle.mock.fleet import make_mock

    mock = make_mock(MockConfig(mission=SWAP_4, plant="ideal", fleet_origins="home"))
    for v in load_fleet(SWAP_4).vehicles:
        vehicle = mock.vehicles[v.id]
        np.testing.assert_allclose(vehicle.model.position, 0.0)  # what MAVLink reports
        p, _ = vehicle.vehicle_enu()  # truth and perception: the mission's frame
        np.testing.assert_allclose(p, [v.mission.start[0], v.mission.start[1], 0.0])
        # the geodetic position is the vehicle's, not the shared origin's
        lat, lon, _ = vehicle._geodetic(vehicle.model.position)
        assert (lat, lon) != mock.vehicles["a" if v.id != "a" else "b"]._geodetic(
            np.zeros(3))[:2]


def test_fleet_mock_options_naming_no_vehicle_are_refused() -> None:
    from vosc_mission.vehicle.mock.config import MockConfig
    from vosc_mission.vehicle.mock.fleet import FleetMockError, make_mock

    with pytest.raises(FleetMockError, match=r"'e' \(ids: a, b, c, d\)"):
        make_mock(MockConfig(mission=SWAP_4, fleet_connect={"e": [("127.0.0.1", 9)]}))
    with pytest.raises(FleetMockError, match="need a fleet mission"):
        make_mock(MockConfig(mission=SINGLE, fleet_tracks={"a": [("127.0.0.1", 9)]}))


def test_read_vehicles_keeps_only_complete_samples(tmp_path: Path) -> None:
    from vosc_mission.vehicle.mock.fleet import VEHICLES_HEADER, read_vehicles

    path = tmp_path / "vehicles.csv"
    path.write_text(VEHICLES_HEADER + "\n"
                    "0.0,a,1,2,3,0,0,0\n0.0,b,4,5,6,0,0,0\n"
                    "0.02,a,1.1,2,3,0,0,0\n")  # b's row of 0.02 s never written
    t, ids, pos = read_vehicles(path)
    assert ids == ("a", "b") and t.tolist() == [0.0]
    np.testing.assert_array_equal(pos[0], [[1, 2, 3], [4, 5, 6]])
