"""Exposure (docs/robustness.md): every listener binds loopback unless told otherwise, nothing
unpickles, evaluates or executes input, and no file path comes from input.

Sockets are checked where the kernel keeps them (/proc/net/udp, udp6, tcp, tcp6), matched
to a process through the socket inodes in /proc/PID/fd.
"""

from __future__ import annotations

import ast
import csv
import ipaddress
import json
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from vosc_mission.mission import MissionError, parse_mission
from vosc_mission.service.config import DEFAULT_TRACKS_URL
from vosc_mission.service.flightlog import FlightLog
from vosc_mission.service.receiver import TrackReceiver, parse_udp_url
from vosc_mission.tracks import Track, decode_message, encode_message
from vosc_mission.vehicle.mock.process import start_mock

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "vosc_mission"
MISSION = ROOT / "tests" / "data" / "fly_e2e.yaml"

pytestmark = pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="needs Linux /proc")


def _hex_addr(field: str) -> tuple[str, int]:
    """'0100007F:1F90' (or the 32-hex-digit IPv6 form) -> ('127.0.0.1', 8080)."""
    host, port = field.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = ipaddress.IPv4Address(raw[::-1])
    else:  # four little-endian 32-bit words
        ip = ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
    return str(ip), int(port, 16)


def _sockets_by_inode() -> dict[str, tuple[str, str, int]]:
    """inode -> (proto, local ip, local port) for UDP sockets and listening TCP sockets."""
    out = {}
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        path = Path("/proc/net") / proto
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            if proto.startswith("tcp") and f[3] != "0A":  # only LISTEN
                continue
            ip, port = _hex_addr(f[1])
            out[f[9]] = (proto, ip, port)
    return out


def _process_sockets(pid: int) -> list[tuple[str, str, int]]:
    inodes = []
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.append(target[8:-1])
    table = _sockets_by_inode()
    return [table[i] for i in inodes if i in table]


def _is_loopback(ip: str) -> bool:
    addr = ipaddress.ip_address(ip)
    mapped = getattr(addr, "ipv4_mapped", None)
    return addr.is_loopback or (mapped is not None and mapped.is_loopback)


def test_the_mock_with_defaults_binds_only_loopback() -> None:
    """MAVLink port, control port and the track sender socket: all on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        with start_mock(mission=str(MISSION), tracks_to=f"127.0.0.1:{rx.getsockname()[1]}") as mock:
            rx.recv(65536)  # the track sender has sent (an unbound socket binds on its first send)
            rx.recv(65536)
            socks = _process_sockets(mock.proc.pid)
            ports = {p for _, _, p in socks}
            assert {mock.mavlink_port, mock.control_port} <= ports, socks
            assert len(socks) >= 3, socks  # mavlink, control, track sender
            exposed = [s for s in socks if not _is_loopback(s[1])]
            assert exposed == [], f"mock sockets bound beyond loopback: {exposed}"


def test_the_track_listener_binds_loopback_by_default() -> None:
    host, port = parse_udp_url(DEFAULT_TRACKS_URL)
    assert host == "127.0.0.1" and port == 14640
    rx = TrackReceiver(host, 0)  # port 0: the default port may be taken on this machine
    try:
        bound_host, bound_port = rx.bind()
        assert bound_host == "127.0.0.1"
        inode = str(os.fstat(rx._sock.fileno()).st_ino)  # noqa: SLF001 - the kernel's view
        assert _sockets_by_inode()[inode] == ("udp", "127.0.0.1", bound_port)
    finally:
        rx.close()


def test_fly_mission_cli_default_is_the_loopback_listener() -> None:
    """`vosc fly-mission` without --tracks listens on DEFAULT_TRACKS_URL (or, with the
    built-in mock, 127.0.0.1:0): no code path binds a wildcard address by itself."""
    src = (PKG / "service" / "app.py").read_text()
    assert 'host, port = "127.0.0.1", 0' in src and "DEFAULT_TRACKS_URL" in src
    for path in PKG.rglob("*.py"):
        text = path.read_text()
        for bad in ('"0.0.0.0"', "'0.0.0.0'", '"::"', "INADDR_ANY"):
            assert bad not in text, f"{path.relative_to(ROOT)} binds {bad}"


# -- nothing from the input is evaluated --------------------------------------------------

FORBIDDEN_MODULES = {"pickle", "cPickle", "_pickle", "marshal", "shelve", "dill", "cloudpickle",
                     "jsonpickle", "joblib", "code", "pty"}
FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__", "execfile", "input"}
FORBIDDEN_ATTRS = {
    ("os", "system"), ("os", "popen"), ("os", "execv"), ("os", "execve"), ("os", "execvp"),
    ("os", "execl"), ("os", "execlp"), ("os", "spawnv"), ("os", "spawnl"), ("os", "startfile"),
    ("yaml", "load"), ("yaml", "load_all"), ("yaml", "unsafe_load"), ("yaml", "unsafe_load_all"),
    ("yaml", "full_load"), ("yaml", "full_load_all"), ("yaml", "Loader"), ("yaml", "UnsafeLoader"),
    ("yaml", "FullLoader"), ("yaml", "CLoader"), ("yaml", "CUnsafeLoader"),
    ("yaml", "CFullLoader"), ("yaml", "add_constructor"), ("pd", "read_pickle"),
    ("pandas", "read_pickle"), ("np", "fromfile"),
}


def _sources() -> list[Path]:
    files = sorted(PKG.rglob("*.py")) + sorted((ROOT / "deploy").rglob("*.py"))
    assert len(files) > 30
    return files


def test_no_module_unpickles_evaluates_or_runs_a_shell() -> None:
    problems = []
    for path in _sources():
        tree = ast.parse(path.read_text(), str(path))
        where = path.relative_to(ROOT)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [(node.module or "").split(".")[0]]
                if node.module == "yaml":
                    names += [f"yaml.{a.name}" for a in node.names]
            else:
                names = []
            for name in names:
                if name in FORBIDDEN_MODULES or name in {f"yaml.{a}" for _, a in FORBIDDEN_ATTRS}:
                    problems.append(f"{where}:{node.lineno}: imports {name}")
            if isinstance(node, ast.Call):
                fn = node.func
                if isinstance(fn, ast.Name) and fn.id in FORBIDDEN_CALLS:
                    problems.append(f"{where}:{node.lineno}: calls {fn.id}()")
                for kw in node.keywords:
                    if kw.arg == "shell" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                        problems.append(f"{where}:{node.lineno}: shell=")
                    if kw.arg == "allow_pickle" and not (isinstance(kw.value, ast.Constant)
                                                         and kw.value.value is False):
                        problems.append(f"{where}:{node.lineno}: allow_pickle=")
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and (node.value.id, node.attr) in FORBIDDEN_ATTRS):
                problems.append(f"{where}:{node.lineno}: uses {node.value.id}.{node.attr}")
            if (isinstance(node, ast.Attribute) and node.attr == "import_module"
                    and where != Path("vosc_mission/planners.py")):
                problems.append(f"{where}:{node.lineno}: importlib.import_module")
    assert problems == []


def test_every_yaml_loader_is_a_safe_loader() -> None:
    """The mission loader's classes derive from SafeLoader/CSafeLoader; python tags fail."""
    import vosc_mission.mission_yaml as mission_mod

    safe = tuple(c for c in (yaml.SafeLoader, getattr(yaml, "CSafeLoader", None)) if c)
    loaders = [v for v in vars(mission_mod).values()
               if isinstance(v, type) and v.__name__.endswith("Loader")]
    assert len(loaders) >= 2  # the pure-Python and the libyaml one
    for cls in loaders:
        assert issubclass(cls, safe), cls
    for doc in ('!!python/object/apply:os.system ["touch /tmp/vosc-pwned"]\n',
                "name: !!python/name:os.system x\n",
                'name: !!python/object/new:os.system ["id"]\n'):
        with pytest.raises(MissionError):
            parse_mission(doc)
    assert not Path("/tmp/vosc-pwned").exists()


def test_planner_names_cannot_import_arbitrary_modules() -> None:
    from vosc_mission.planners import make_planner, planner_class

    for name in ("os", "subprocess", "vosc_mission.cli", "../vosc", "vosc_mission.core.planner"):
        with pytest.raises(ValueError):
            planner_class(name)
    with pytest.raises(ValueError):
        make_planner("os", None)  # type: ignore[arg-type]


# -- paths ----------------------------------------------------------------------------------


def test_track_ids_from_the_network_stay_csv_cells_not_paths(tmp_path: Path) -> None:
    """An id is written only as one (quoted) CSV cell: no file is named after it."""
    hostile = '../../evil,"x";rm -rf ~'
    msg = encode_message([Track(hostile, time.time(), np.array([1.0, 2.0, 3.0]), radius=0.5)],
                         time.time())
    (tr,) = decode_message(msg)
    assert tr.id == hostile
    log = FlightLog(tmp_path / "log")
    log.track(0.0, time.time(), tr)
    log.close()
    assert sorted(p.name for p in tmp_path.rglob("*")) == sorted(
        ["log", "events.jsonl", "flight.mcap", "obstacles.csv", "tracks.csv", "trajectory.csv"])
    from tests.mcapcheck import read_mcap

    assert [m["id"] for m in read_mcap(tmp_path / "log" / "flight.mcap")["messages"]["/tracks"]] \
        == [hostile]  # in the MCAP copy too, only a string inside a message
    with (tmp_path / "log" / "tracks.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["id"] for r in rows] == [hostile]


def test_mock_control_port_takes_no_paths_and_refuses_unknown_keys(tmp_path: Path) -> None:
    target = tmp_path / "written-by-request"
    with start_mock() as mock:
        for req in ({"cmd": "fault", "log": str(target)}, {"cmd": "fault", "log_dir": str(target)},
                    {"cmd": "open", "path": str(target)}, {"cmd": "fault", "mission": str(target)}):
            reply = mock.control(req)
            assert reply.get("ok") is False, (req, reply)
        status = mock.status()
        assert status["ok"] is True
    assert not target.exists()
    json.dumps(status)  # plain JSON back, nothing else
