"""A newcomer's first mistakes get one line naming the fix: a mission path with a typo,
a track port already in use, no vehicle at the --connect URL."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vosc_mission.cli import app
from vosc_mission.commands.fly import connect_hint, fly_cmd

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "paper_single_dynamic.yaml"


def _fly(tmp_path: Path, mission: Path = MISSION, **kw) -> int:
    args = dict(mission=mission, connect="udpout://127.0.0.1:9", tracks=None,
                log_dir=tmp_path / "log", rate=50.0, on_exit="hold", planner="vosc",
                connect_timeout=1.0, timeout=None)  # fmt: skip
    args.update(kw)
    return fly_cmd(**args)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mission_typo_names_the_file_and_the_near_match(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    res = CliRunner().invoke(app, ["validate", "missions/paper_single_dynamc.yaml"])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert lines == ["missions/paper_single_dynamc.yaml: <file>: no such file; "
                     "did you mean missions/paper_single_dynamic.yaml?"]  # fmt: skip
    res = CliRunner().invoke(app, ["validate", "head_on.yml"])  # found in missions/cases
    assert res.exit_code == 2 and "did you mean missions/cases/head_on.yaml?" in res.output
    res = CliRunner().invoke(app, ["validate", "missions/zzzzzzzz.yaml"])
    assert res.exit_code == 2 and "did you mean" not in res.output


def test_fly_mission_typo_is_one_line_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(ROOT)
    assert _fly(tmp_path, Path("missions/paper_multi_dynamik.yaml")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["vosc fly-mission: missions/paper_multi_dynamik.yaml: <file>: no such file; "
                   "did you mean missions/paper_multi_dynamic.yaml?"]  # fmt: skip


def test_track_port_in_use_names_the_port_and_a_free_one_before_compiling(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert _fly(tmp_path, tracks=f"udp://127.0.0.1:{port}") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # no compile notice: refused before the kernels
    assert f"udp://127.0.0.1:{port}" in err[0] and "already in use" in err[0]
    assert "give another port, e.g. --tracks udp://127.0.0.1:" in err[0]
    suggested = int(err[0].rsplit("udp://127.0.0.1:", 1)[1].split(",")[0])
    assert suggested != port
    assert not (tmp_path / "log").exists()


def test_no_vehicle_exits_4_naming_the_url_and_what_to_check(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"udpin://127.0.0.1:{_free_udp_port()}"
    code = _fly(tmp_path, connect=url, connect_timeout=0.5,
                tracks=f"udp://127.0.0.1:{_free_udp_port()}")  # fmt: skip
    assert code == 4
    captured = capsys.readouterr()
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith(f"vosc fly-mission: no autopilot heard on {url} within 0.5 s (exit 4)")
    assert "is PX4 running" in last and "14540 + instance" in last
    assert "Traceback" not in captured.err and captured.out == ""


def test_connect_hint_follows_the_url_scheme() -> None:
    assert "UDP port 14541" in connect_hint("udpin://0.0.0.0:14541")
    assert "listening on 10.0.0.2:14580" in connect_hint("udpout://10.0.0.2:14580")
    serial = connect_hint("serial:///dev/ttyAMA0:921600")
    assert "/dev/ttyAMA0 at 921600 baud" in serial and "MAV_1_CONFIG" in serial
    assert "is PX4 running" in connect_hint("tcpout://1.2.3.4:5760")
