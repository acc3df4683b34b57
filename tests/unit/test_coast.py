"""The coast on the last obstacle picture after the perception is lost (core.coast):
prediction, and when the vehicle may stop where it is."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vosc_mission.core.coast import CoastParams, clear_to_stop, predict
from vosc_mission.core.types import Obstacles

P = CoastParams(max_s=3.0, horizon_s=6.0, descent_mps=1.0, margin_m=1.0, accel_sigma=0.2)


def one(pos, vel, radius=0.5, sigma=0.0) -> Obstacles:
    return Obstacles(("o",), np.array([pos], float), np.array([vel], float),
                     np.array([radius]), np.eye(3)[None] * sigma ** 2)


def test_predict_moves_at_constant_velocity_and_grows_the_uncertainty() -> None:
    pic = one([10.0, 0.0, 5.0], [-2.0, 0.0, 0.0], sigma=0.1)
    later = predict(pic, 1.5, P)
    np.testing.assert_allclose(later.position, [[7.0, 0.0, 5.0]])
    np.testing.assert_allclose(later.velocity, pic.velocity)
    grown = 0.1 ** 2 + (0.5 * 0.2 * 1.5 ** 2) ** 2
    np.testing.assert_allclose(np.diag(later.covariance[0]), [grown] * 3)
    assert len(predict(Obstacles.empty(), 1.0, P)) == 0


def test_an_obstacle_on_its_way_to_the_vehicle_forbids_stopping() -> None:
    """Held at 5 m, an obstacle 12 m away closing at 3 m/s passes through within 4 s."""
    assert not clear_to_stop(predict(one([12.0, 0.0, 5.0], [-3.0, 0.0, 0.0]), 0.0, P),
                             np.array([0.0, 0.0, 5.0]), 0.2, P)


def test_an_obstacle_through_the_column_below_forbids_landing() -> None:
    """It passes 3 m below the vehicle 3 s from now: clear of the held position, not of
    the descent (1 m/s) that reaches that height then."""
    pic = one([9.0, 0.0, 2.0], [-3.0, 0.0, 0.0])
    pos = np.array([0.0, 0.0, 5.0])
    held_only = CoastParams(**{**P.__dict__, "descent_mps": 0.0})
    assert clear_to_stop(predict(pic, 0.0, P), pos, 0.2, held_only)
    assert not clear_to_stop(predict(pic, 0.0, P), pos, 0.2, P)


def test_receding_and_distant_obstacles_allow_stopping() -> None:
    pos = np.array([0.0, 0.0, 5.0])
    assert clear_to_stop(predict(one([6.0, 0.0, 5.0], [2.0, 0.0, 0.0]), 0.0, P), pos, 0.2, P)
    assert clear_to_stop(predict(Obstacles.empty(), 0.0, P), pos, 0.2, P)


@settings(max_examples=100, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-5, 5), st.floats(-5, 5),
       st.floats(0.0, 3.0))
def test_clear_means_clear_at_every_instant_of_the_horizon(x, y, vx, vy, age) -> None:
    """Whenever stopping is allowed, the predicted obstacle keeps at least the radii plus
    the margin from the held vehicle over a fine grid of the horizon."""
    pic = one([x, y, 5.0], [vx, vy, 0.0])
    pos = np.array([0.0, 0.0, 5.0])
    if clear_to_stop(predict(pic, age, P), pos, 0.2, P):
        for s in np.linspace(0.0, P.horizon_s, 601):
            at = predict(pic, age + s, P).position[0]
            assert np.linalg.norm(at - pos) >= 0.5 + 0.2 + P.margin_m - 0.05


@pytest.mark.parametrize("age", [0.0, 2.0])
def test_an_old_picture_is_less_certain(age: float) -> None:
    """The same obstacle, at rest 1.0 m beyond the radii and the margin, seen `age` s
    earlier: fresh, stopping is allowed; 2 s old, three std devs of its possible drift
    (3 x 0.2 x 2^2 / 2 = 1.2 m) are more than the metre to spare."""
    pos = np.array([0.0, 0.0, 5.0])
    pic = one([0.5 + 0.2 + P.margin_m + 1.0, 0.0, 5.0], [0.0, 0.0, 0.0])
    assert clear_to_stop(predict(pic, age, P), pos, 0.2, P) is (age == 0.0)


class _Log:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []

    def event(self, name: str, t, **fields) -> None:
        self.events.append((name, fields))


class _Intake:
    last_ok: float | None = 100.0
    last_heard: float | None = 100.0


def _service(picture: Obstacles | None, taken: float = 100.0):
    """The feed checks (service.feedhealth.FeedHealth) on a stand-in for the service."""
    from types import SimpleNamespace

    from vosc_mission.service.config import ServiceConfig
    from vosc_mission.service.feedhealth import FeedHealth

    class Svc(FeedHealth):
        pass

    svc = Svc()
    svc.cfg = ServiceConfig(connect_url="udpin://127.0.0.1:1", log_dir=None)  # type: ignore[arg-type]
    svc.intake, svc.log, svc.coast_params = _Intake(), _Log(), CoastParams()
    svc.mission = SimpleNamespace(vehicle=SimpleNamespace(body_radius=0.2))
    svc._picture = None if picture is None else (taken, picture)
    svc._coast = None
    svc._feed_warned = False
    return svc


def test_perception_lost_coasts_on_the_last_picture_then_ends() -> None:
    """Feed silent for 1.2 s with an obstacle closing on the vehicle: no abort yet, the
    picture is flown, predicted; once the coast's 3 s are over the mission ends with the
    loss's reason and the nearest obstacle."""
    from vosc_mission.service.outcome import Abort

    pos = np.array([0.0, 0.0, 5.0])
    svc = _service(one([12.0, 0.0, 5.0], [-2.0, 0.0, 0.0]))
    svc._check_feed(10.0, 101.2)
    assert svc._coast is not None and svc.log.events[-1][0] == "coast"
    seen = svc._coasting(10.0, 101.2, pos)
    np.testing.assert_allclose(seen.position, [[12.0 - 2.0 * 1.2, 0.0, 5.0]])
    svc._check_feed(11.0, 102.2)  # still silent: the coast goes on
    svc._coasting(11.0, 102.2, pos)
    with pytest.raises(Abort) as end:
        svc._coasting(13.0, 104.3, pos)
    assert "perception lost" in end.value.reason and "not yet clear" in end.value.reason
    assert "nearest o" in end.value.reason


def test_perception_lost_ends_at_once_when_nothing_threatens_and_resumes_if_back() -> None:
    from vosc_mission.service.outcome import Abort

    pos = np.array([0.0, 0.0, 5.0])
    svc = _service(one([30.0, 0.0, 5.0], [2.0, 0.0, 0.0]))  # far and receding
    svc._check_feed(10.0, 101.2)
    with pytest.raises(Abort) as end:
        svc._coasting(10.0, 101.2, pos)
    assert "clear of every one" in end.value.reason
    # no picture at all (or an old one): the old behaviour, at once
    with pytest.raises(Abort):
        _service(None)._check_feed(10.0, 101.2)
    with pytest.raises(Abort):
        _service(one([12.0, 0.0, 5.0], [-2.0, 0.0, 0.0]), taken=90.0)._check_feed(10.0, 101.2)
    # the feed back during the coast: the coast ends, the mission goes on
    svc = _service(one([12.0, 0.0, 5.0], [-2.0, 0.0, 0.0]))
    svc._check_feed(10.0, 101.2)
    svc.intake.last_ok = 101.5
    svc._check_feed(10.5, 101.6)
    assert svc._coast is None and svc.log.events[-1][0] == "perception_back"
