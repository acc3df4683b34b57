"""Run the mock vehicle as a child process: `start_mock(...)` (context manager).

    with start_mock(mission="missions/crossing.yaml", tracks_to="127.0.0.1:5005") as mock:
        url = mock.mavsdk_url            # "udpout://127.0.0.1:PORT" for MAVSDK
        mock.fault(link_drop=2.0)        # control port, JSON datagram
        mode = mock.status()["mode"]

Keyword options map to the command-line flags (`refuse_arm=True` -> `--refuse-arm`,
`connect_to=[...]` -> repeated `--connect-to`). No pymavlink import here.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import IO, Any


class MockError(RuntimeError):
    """The mock did not start, or its control port did not answer."""


def _flags(options: Mapping[str, Any]) -> list[str]:
    args: list[str] = []
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if value is None or value is False:
            continue
        if value is True:
            args.append(flag)
        elif isinstance(value, (list, tuple)) and key in ("wind", "home"):
            args += [flag, ",".join(str(v) for v in value)]
        elif isinstance(value, (list, tuple)):
            for item in value:
                args += [flag, str(item)]
        elif isinstance(value, dict):
            for name, v in value.items():  # param={"MIS_TAKEOFF_ALT": 5}
                args += [flag, f"{name}={v}"]
        else:
            args += [flag, str(value)]
    return args


class MockProcess:
    """Handle of a running mock: ports, control-port helpers, termination."""

    def __init__(self, proc: subprocess.Popen, ready: dict, host: str = "127.0.0.1") -> None:
        self.proc = proc
        self.ready = ready
        self.host = host
        self.mavlink_port: int = int(ready["mavlink_port"])
        self.control_port: int = int(ready["control_port"])
        self.pid: int = proc.pid
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._seq = 0

    @property
    def mavsdk_url(self) -> str:
        """Connection URL for MAVSDK (it speaks first; the mock answers whoever it hears)."""
        return f"udpout://{self.host}:{self.mavlink_port}"

    def control(self, request: dict, timeout: float = 1.0, retries: int = 3) -> dict:
        """Send one JSON request to the control port and return the reply (MockError if none)."""
        self._seq += 1
        req = dict(request, id=self._seq)
        data = json.dumps(req).encode()
        for _ in range(retries):
            self._sock.sendto(data, (self.host, self.control_port))
            self._sock.settimeout(timeout / retries)
            deadline = time.monotonic() + timeout / retries
            while time.monotonic() < deadline:
                try:
                    raw, _ = self._sock.recvfrom(65_535)
                except (socket.timeout, ConnectionRefusedError):
                    break
                reply = json.loads(raw)
                if reply.get("id") == self._seq:
                    return reply
        raise MockError(f"mock control port {self.control_port} did not answer {request!r}")

    def status(self) -> dict:
        return self.control({"cmd": "status"})

    def fault(self, **faults: Any) -> dict:
        """Switch faults, e.g. fault(link_drop=2.0, refuse_offboard=True). Raises on refusal."""
        reply = self.control({"cmd": "fault", **faults})
        if not reply.get("ok"):
            raise MockError(f"fault refused: {reply.get('error')}")
        return reply

    def wait_for(self, predicate, timeout: float = 5.0, period: float = 0.05) -> dict:
        """Poll status() until predicate(status) is true; returns that status or raises."""
        deadline = time.monotonic() + timeout
        st = self.status()
        while not predicate(st):
            if time.monotonic() > deadline:
                raise MockError(f"timed out after {timeout:g} s; last status: {st}")
            time.sleep(period)
            st = self.status()
        return st

    def terminate(self, timeout: float = 5.0) -> int:
        """SIGTERM (logs flushed, exit 0), SIGKILL after `timeout` s. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        self._sock.close()
        if self.proc.stdout:
            self.proc.stdout.close()
        return int(self.proc.returncode)


def _read_ready(proc: subprocess.Popen, timeout: float) -> dict:
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    buf = b""
    deadline = time.monotonic() + timeout
    try:
        while b"\n" not in buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise MockError(f"mock did not report ready within {timeout:g} s")
            if not sel.select(left):
                continue
            chunk = os.read(proc.stdout.fileno(), 4096)
            if not chunk:
                code = proc.wait(5)
                raise MockError(f"mock exited with code {code} before ready")
            buf += chunk
    finally:
        sel.close()
    ready = json.loads(buf.split(b"\n", 1)[0])
    if ready.get("event") != "ready":
        raise MockError(f"unexpected first line from the mock: {ready!r}")
    return ready


def launch_mock(*, stderr: IO | int | None = None, timeout: float = 15.0,
                extra_args: list[str] | None = None, **options: Any) -> MockProcess:
    """Start the mock and wait for its ready line (the caller must terminate() it)."""
    opts = {"exit_with_parent": True, **options}
    cmd = [sys.executable, "-m", "vosc_mission.vehicle.mock", *_flags(opts), *(extra_args or [])]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # Own session: a Ctrl-C at the terminal goes to the service alone, which then lands
    # the mock vehicle; the mock still exits with its parent (exit_with_parent).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, stdin=subprocess.DEVNULL,
                            env=env, start_new_session=True)
    try:
        ready = _read_ready(proc, timeout)
    except BaseException:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        if proc.stdout:
            proc.stdout.close()
        raise
    return MockProcess(proc, ready)


@contextmanager
def start_mock(*, stderr: IO | int | None = None, timeout: float = 15.0,
               extra_args: list[str] | None = None, **options: Any) -> Iterator[MockProcess]:
    """Context manager: launch the mock, yield its handle, terminate it on exit (no orphan).

    `options` are the command-line options with underscores (mission=..., log=DIR,
    tracks_to="127.0.0.1:PORT", refuse_offboard=True, param={"MIS_TAKEOFF_ALT": 5}, ...).
    The child also exits by itself if this process dies (--exit-with-parent).
    """
    handle = launch_mock(stderr=stderr, timeout=timeout, extra_args=extra_args, **options)
    try:
        yield handle
    finally:
        handle.terminate()
