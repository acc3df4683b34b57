"""The fly-mission status: snapshot -> line (pure), the printer's two modes, the service's
snapshot over a flight against the in-process fake vehicle, and a route PX4's limits
leave unflyable refused before arming."""

from __future__ import annotations

import asyncio
import dataclasses
import io
from pathlib import Path

import numpy as np

from tests.fakes import MISSION_YAML, FakeLink, GoalPlanner
from vosc_mission.core.types import Obstacles
from vosc_mission.envelope import Envelope, slowest_leg, unflyable
from vosc_mission.mission import load_mission
from vosc_mission.preflight import MIN_CRUISE
from vosc_mission.service.app import report_status
from vosc_mission.service.config import ExitCode, ServiceConfig
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver
from vosc_mission.service.runner import FlightService
from vosc_mission.service.status import (
    PHASES,
    FlightStatus,
    StatusPrinter,
    ctrl_c_notice,
    format_status,
)

MID = FlightStatus(at=11.0, phase="mission", mission_t=12.34, goal_m=10.26, speed=3.94,
                   mode="avoid", nearest_id="dyn-1", nearest_clearance=2.314,
                   setpoints=600, tracks=240)
ONE_S_EARLIER = FlightStatus(at=10.0, phase="mission", mission_t=11.34, setpoints=550,
                             tracks=220)


def test_a_known_snapshot_gives_a_known_line() -> None:
    assert format_status(MID, ONE_S_EARLIER) == (
        "mission | t  12.3 s | goal  10.3 m |  3.9 m/s | mode avoid | nearest dyn-1 2.31 m"
        " | setpoints 50.0 Hz | tracks 20.0/s")


def test_while_landing_the_line_gives_the_altitude_not_the_goal() -> None:
    landing = FlightStatus(at=90.0, phase="landing", mission_t=80.04, goal_m=61.2,
                           altitude=42.46, speed=1.02, tracks=30)
    assert format_status(landing) == "landing | t  80.0 s | alt  42.5 m |  1.0 m/s"
    assert format_status(dataclasses.replace(landing, phase="finish")) == (
        "finish | t  80.0 s | goal  61.2 m |  1.0 m/s")


def test_unknown_fields_are_left_out() -> None:
    assert format_status(FlightStatus(at=0.0, phase="connect")) == "connect"
    line = format_status(FlightStatus(at=1.0, phase="mission", mission_t=0.5, goal_m=3.0,
                                      speed=0.0, mode="track"))
    assert line == "mission | t   0.5 s | goal   3.0 m |  0.0 m/s | mode track | no obstacle in range"


def test_no_setpoint_rate_across_the_start_of_the_mission() -> None:
    before = FlightStatus(at=10.0, phase="offboard_start", setpoints=0, tracks=220)
    assert "Hz" not in format_status(MID, before) and "tracks 20.0/s" in format_status(MID, before)


def test_snapshot_from_vehicle_state_and_obstacles() -> None:
    obs = Obstacles(("a", "b"), np.array([[5.0, 0, 2], [2.0, 0, 2]]), np.zeros((2, 3)),
                    np.array([1.0, 0.5]))
    s = FlightStatus.of(3.0, "mission", 1.0, np.array([0.0, 0, 2]), np.array([3.0, 4, 0]),
                        np.array([10.0, 0, 2]), "avoid", obs, body_radius=0.3, setpoints=5,
                        tracks=7)
    assert (s.goal_m, s.speed, s.nearest_id) == (10.0, 5.0, "b")
    assert abs(s.nearest_clearance - 1.2) < 1e-12
    unknown = FlightStatus.of(0.0, "connect", None, np.full(3, np.nan), np.full(3, np.nan),
                              np.zeros(3))
    assert unknown.goal_m is None and unknown.speed is None and unknown.nearest_id is None
    assert unknown.altitude is None


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_one_line_is_rewritten_and_ctrl_c_said_once() -> None:
    out = Tty()
    p = StatusPrinter(out, tty=True, on_exit="hold", prefix="", width=60)
    p.update(FlightStatus(at=0.0, phase="takeoff"))
    p.update(ONE_S_EARLIER)
    p.update(MID)
    p.write_above("a log line\n")
    p.close()
    text = out.getvalue()
    assert text.count(ctrl_c_notice("hold")) == 1
    assert ctrl_c_notice("hold") == "Ctrl-C: stop offboard, then hold (again: stop waiting)"
    # every status text starts at the line's beginning and is cut to the width
    drawn = [seg.split("\x1b[K")[0] for seg in text.split("\r") if seg.strip("\x1b[K")]
    assert all(len(seg) <= 59 for seg in drawn if not seg.startswith(("Ctrl-C", "a log")))
    assert "\ra log line\n" in text.replace("\x1b[K", "")
    assert text.endswith("\n") and text.count("\n") == 3  # notice, log line, the last line ended


def test_without_a_terminal_a_line_per_phase_and_every_5_s() -> None:
    out = io.StringIO()
    p = StatusPrinter(out, tty=False, on_exit="land", every=5.0, prefix="vosc: ")
    for i, phase in enumerate(("connect", "connect", "ready", "mission")):
        p.update(FlightStatus(at=float(i) * 0.25, phase=phase))
    for k in range(1, 45):  # 11 s of the mission at 4 Hz: two lines more
        p.update(FlightStatus(at=0.75 + 0.25 * k, phase="mission", mission_t=0.25 * k))
    p.update(FlightStatus(at=20.0, phase="finish"))
    p.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert [ln.split(" | ")[0] for ln in lines] == [
        "vosc: connect", "vosc: ready", "vosc: " + ctrl_c_notice("land"), "vosc: mission",
        "vosc: mission", "vosc: mission", "vosc: finish"]


def load_mission_text(text: str, path: Path):
    path.write_text(text)
    return load_mission(path)


def _service(tmp_path: Path, link, mission_text: str = MISSION_YAML,
             on_exit: str = "hold") -> FlightService:
    mission = load_mission_text(mission_text, tmp_path / "m.yaml")
    receiver = TrackReceiver("127.0.0.1", 0)
    receiver.bind()
    config = ServiceConfig(connect_url="udpout://127.0.0.1:1", log_dir=tmp_path / "log",
                           on_exit=on_exit)
    return FlightService(mission, config, link, receiver, GoalPlanner([4, 0, 1]),
                         FlightLog(tmp_path / "log"))


def test_the_service_snapshot_follows_the_flight(tmp_path: Path) -> None:
    seen: list[FlightStatus] = []
    link = FakeLink()

    async def main():
        service = _service(tmp_path, link, on_exit="land")
        service.on_phase = lambda: seen.append(service.status())
        reporter = asyncio.create_task(report_status(service.status, seen.append, every=0.05))
        try:
            return await service.run()
        finally:
            reporter.cancel()
            await link.close()

    result = asyncio.run(main())
    assert result.code == ExitCode.OK, result.reason
    phases = list(dict.fromkeys(s.phase for s in seen if s.phase != "init"))
    assert phases == list(PHASES[1:]), phases  # every phase seen, in order
    flying = [s for s in seen if s.phase == "mission" and s.mode is not None]
    assert flying and flying[-1].setpoints > flying[0].setpoints
    assert flying[-1].goal_m < flying[0].goal_m and flying[-1].mission_t > 0
    landing = [s for s in seen if s.phase == "landing"]
    assert link.commands[-1] == "land" and not (link.in_air or link.armed)
    assert landing[0].altitude > 0.5 and landing[-1].altitude < 0.1  # from the goal down
    assert landing[-1].goal_m > landing[0].goal_m  # what the line no longer shows
    lines = [format_status(s) for s in landing]
    assert all(ln.startswith("landing | t ") and " | alt " in ln and "goal" not in ln
               for ln in lines), lines


class LimitedLink(FakeLink):
    """The fake vehicle with PX4 speed limits to read."""

    def __init__(self, params: dict[str, float]) -> None:
        super().__init__()
        self.params = params

    async def read_params(self, names):
        return {n: self.params.get(n) for n in names}


def test_a_route_px4_cannot_fly_is_refused_before_arming(tmp_path: Path) -> None:
    link = LimitedLink({"MPC_XY_VEL_MAX": 0.1})

    async def main():
        try:
            return await _service(tmp_path, link).run()
        finally:
            await link.close()

    result = asyncio.run(main())
    assert result.code == ExitCode.UNFLYABLE == 11
    assert result.reason == (f"mission {tmp_path / 'm.yaml'}: PX4's limits leave 0.10 m/s along leg 1 "
                             "(MPC_XY_VEL_MAX 0.1, under 0.3 m/s): raise it")
    assert link.commands == [] and not link.armed


CLIMB_AND_DROP = MISSION_YAML.replace("  - [4, 0, 1]\n", "  - [4, 0, 1]\n  - [4, 0, 6]\n  - [5, 0, 1]\n")


def test_the_slowest_leg_names_the_limit_and_the_fix(tmp_path: Path) -> None:
    mission = load_mission_text(CLIMB_AND_DROP, tmp_path / "drop.yaml")
    env = Envelope.from_params({"MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 0.1})
    slow = slowest_leg(mission, env)
    assert slow is not None and (slow.leg, slow.param, slow.value) == (3, "MPC_Z_VEL_MAX_DN", 0.1)
    assert abs(slow.speed - 0.1 * np.hypot(1, 5) / 5) < 1e-9
    assert unflyable(mission, env, MIN_CRUISE) == (
        f"mission {tmp_path / 'drop.yaml'}: PX4's limits leave 0.10 m/s along leg 3 (MPC_Z_VEL_MAX_DN 0.1, "
        "under 0.3 m/s): raise it or flatten the route")
    assert unflyable(mission, Envelope.from_params({"MPC_Z_VEL_MAX_DN": 1.5}), MIN_CRUISE) is None
    slow_by_choice = load_mission_text(MISSION_YAML.replace("max_speed: 3.0", "max_speed: 0.2"),
                                       tmp_path / "slow.yaml")
    assert unflyable(slow_by_choice, Envelope(), MIN_CRUISE) is None
