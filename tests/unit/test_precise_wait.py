"""The setpoint loop's precise wait (service.runner.wait_precise): returns at the deadline,
not before; returns at once when the track socket gets a datagram to act on."""

from __future__ import annotations

import socket
import threading
import time

from vosc_mission.service.runner import wait_precise


def _pair() -> tuple[socket.socket, socket.socket]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return rx, tx


def test_waits_until_the_deadline_without_traffic() -> None:
    rx, tx = _pair()
    try:
        for fd in (rx.fileno(), None):
            when = time.monotonic() + 0.01
            assert wait_precise(time.monotonic, when, fd, lambda: True) is False
            assert time.monotonic() >= when
    finally:
        rx.close()
        tx.close()


def test_a_datagram_ends_the_wait_early_and_is_read() -> None:
    rx, tx = _pair()
    got: list[bytes] = []

    def read() -> bool:
        got.append(rx.recv(100))
        return True

    timer = threading.Timer(0.02, lambda: tx.sendto(b"track", rx.getsockname()))
    try:
        when = time.monotonic() + 2.0
        timer.start()
        assert wait_precise(time.monotonic, when, rx.fileno(), read) is True
        assert time.monotonic() < when
        assert got == [b"track"]
    finally:
        timer.cancel()
        rx.close()
        tx.close()


def test_data_not_worth_acting_on_keeps_waiting() -> None:
    """read() says nothing to act on (junk, oversize): the wait goes on to the deadline."""
    rx, tx = _pair()
    reads: list[int] = []

    def read() -> bool:
        rx.recv(100)
        reads.append(1)
        return False

    try:
        tx.sendto(b"junk", rx.getsockname())
        when = time.monotonic() + 0.05
        assert wait_precise(time.monotonic, when, rx.fileno(), read) is False
        assert time.monotonic() >= when and reads == [1]
    finally:
        rx.close()
        tx.close()
