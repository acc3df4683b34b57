"""Track feed intake: a UDP listener on the event loop and a budgeted decoder.

The socket is read in the event loop's reader callback in bounded batches (kernel receive
time stamps via SO_TIMESTAMPNS where the OS has them); raw datagrams wait in a bounded
deque. `TrackIntake.process` decodes them under a time budget, checks the stamps against
the clock, feeds the track table and counts every refusal by reason. Nothing here raises
on bad input: a flood costs bounded time per wake-up and bounded memory.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import struct
import sys
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable
from typing import Any

from vosc_mission.core import tracking
from vosc_mission.core.tracking import TrackTable
from vosc_mission.tracks import MAX_DATAGRAM, Track, TrackError, decode_message

log = logging.getLogger(__name__)

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform == "linux" else None)
_TS = struct.Struct("@ll")
READ_BATCH = 256  # datagrams read per reader callback at most (~1 ms)
RCVBUF = 1 << 18  # bytes of kernel receive buffer asked: small, so old datagrams are not hoarded


def parse_udp_url(url: str) -> tuple[str, int]:
    """'udp://HOST:PORT' -> (host, port). Raises ValueError with a one-line message."""
    if not url.startswith("udp://"):
        raise ValueError(f"--tracks: expected udp://HOST:PORT, got {url!r}")
    host, sep, port = url[len("udp://") :].rpartition(":")
    if not sep or not host:
        raise ValueError(f"--tracks: expected udp://HOST:PORT, got {url!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--tracks: port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--tracks: port {p} outside 0..65535")
    return host.strip("[]"), p


class FairQueue:
    """Bounded per-sender queues of (data, arrival), popped round-robin over senders.

    A flooding sender fills only its own share: when the total (datagrams or bytes) is
    over its bound, the oldest datagram of the sender with the most waiting is dropped,
    so a well-behaved perception process keeps getting its few datagrams through.
    """

    def __init__(self, max_items: int = 256, max_bytes: int = 4 << 20, max_senders: int = 32) -> None:
        self.max_items, self.max_bytes, self.max_senders = max_items, max_bytes, max_senders
        self._q: OrderedDict[Any, deque[tuple[bytes, float]]] = OrderedDict()
        self._n = 0
        self._bytes = 0

    def __len__(self) -> int:
        return self._n

    def push(self, sender: Any, data: bytes, arrival: float) -> int:
        """Queue one datagram; returns how many older datagrams were dropped to make room."""
        q = self._q.get(sender)
        dropped = 0
        if q is None:
            if len(self._q) >= self.max_senders:  # forget the least recently heard sender
                _, old = self._q.popitem(last=False)
                dropped += len(old)
                self._n -= len(old)
                self._bytes -= sum(len(d) for d, _ in old)
            q = self._q[sender] = deque()
        else:
            self._q.move_to_end(sender)
        q.append((data, arrival))
        self._n += 1
        self._bytes += len(data)
        while self._n > self.max_items or self._bytes > self.max_bytes:
            victim = max(self._q.values(), key=len)
            d, _ = victim.popleft()
            self._n -= 1
            self._bytes -= len(d)
            dropped += 1
        return dropped

    def pop(self) -> tuple[bytes, float] | None:
        """The oldest datagram of the next sender in turn, or None when empty."""
        while self._q:
            sender, q = next(iter(self._q.items()))
            if not q:
                del self._q[sender]
                continue
            item = q.popleft()
            self._q.move_to_end(sender)  # round robin: this sender goes to the back
            if not q:
                del self._q[sender]
            self._n -= 1
            self._bytes -= len(item[0])
            return item
        return None

    def clear(self) -> int:
        n = self._n
        self._q.clear()
        self._n = self._bytes = 0
        return n


class TrackReceiver:
    """Non-blocking UDP socket read on the event loop into a bounded fair queue.

    Each datagram is queued with its arrival time, a UNIX time (s): the kernel's receive
    stamp where available. Datagrams the kernel had to drop (receive buffer full) are
    counted as `kernel_dropped` (SO_RXQ_OVFL, Linux).
    """

    def __init__(self, host: str, port: int, queue_max: int = 256,
                 on_arrival: Callable[[], None] | None = None) -> None:
        self.host, self.port = host, port
        self.queue = FairQueue(max_items=queue_max)
        self.counters: Counter[str] = Counter()
        self.on_arrival = on_arrival
        self.kernel_drops_at = -math.inf  # UNIX time when kernel drops were last seen
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._buf = bytearray(MAX_DATAGRAM + 1)
        self._view = memoryview(self._buf)
        self._kernel_ts = False
        self._ovfl = False
        self._ovfl_last = 0

    def bind(self) -> tuple[str, int]:
        """Bind the socket (port 0 = a free one). Returns the bound (host, port). Raises OSError."""
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((self.host, self.port))
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            if _SO_TIMESTAMPNS is not None:
                try:
                    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                    self._kernel_ts = True
                except OSError:
                    self._kernel_ts = False
            if _SO_RXQ_OVFL is not None:
                try:
                    sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
                    self._ovfl = True
                except OSError:
                    self._ovfl = False
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self.host, self.port = sock.getsockname()[:2]
        return self.host, self.port

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start reading on `loop` (binds first if needed)."""
        if self._sock is None:
            self.bind()
        assert self._sock is not None
        self._loop = loop
        loop.add_reader(self._sock.fileno(), self._on_readable)

    def close(self) -> None:
        if self._sock is not None:
            if self._loop is not None and not self._loop.is_closed():
                with contextlib.suppress(Exception):
                    self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None

    def push(self, data: bytes, arrival: float, sender: Any = None) -> None:
        """Queue one datagram as if it had been received (also used by tests)."""
        dropped = self.queue.push(sender, data, arrival)
        if dropped:
            self.counters["queue_full"] += dropped

    def _on_readable(self) -> None:
        sock = self._sock
        if sock is None:
            return
        got = 0
        anc = ((socket.CMSG_SPACE(_TS.size) if self._kernel_ts else 0)
               + (socket.CMSG_SPACE(4) if self._ovfl else 0))
        for _ in range(READ_BATCH):
            try:
                n, ancdata, flags, addr = sock.recvmsg_into([self._view], anc)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP errors surfacing on the socket
                self.counters["socket_error"] += 1
                break
            arrival = None
            for level, kind, data in ancdata:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == _SO_TIMESTAMPNS and len(data) >= _TS.size:
                    sec, nsec = _TS.unpack_from(data)
                    arrival = sec + nsec * 1e-9
                elif kind == _SO_RXQ_OVFL and len(data) >= 4:
                    total = int.from_bytes(data[:4], sys.byteorder)
                    if total > self._ovfl_last:
                        self.counters["kernel_dropped"] += total - self._ovfl_last
                        self._ovfl_last = total
                        self.kernel_drops_at = time.time()
            if arrival is None:
                arrival = time.time()
            self.counters["datagrams"] += 1
            if flags & socket.MSG_TRUNC or n > MAX_DATAGRAM:
                self.counters["oversize"] += 1
                continue
            self.push(bytes(self._view[:n]), arrival, addr)
            got += 1
        if got and self.on_arrival is not None:
            self.on_arrival()


class TrackIntake:
    """Decode queued datagrams into the track table, with per-reason drop counters.

    `answered()` hands out the arrival times of the datagrams that contributed tracks
    since the last call, for track-to-setpoint latency.
    """

    def __init__(self, receiver: TrackReceiver, table: TrackTable, max_age: float,
                 max_future: float, on_track: Callable[[Track, float], None] | None = None,
                 max_pending: int = 4096) -> None:
        self.receiver = receiver
        self.table = table
        self.max_age = max_age
        self.max_future = max_future
        self.on_track = on_track
        self.counters = receiver.counters  # one Counter for the whole intake
        self._pending: deque[float] = deque(maxlen=max_pending)
        self.last_ok: float | None = None  # UNIX arrival of the last current message (heartbeats too)
        self.last_heard: float | None = None  # UNIX arrival of the last decodable message
        # a fleet's peers: their states arrive as tracks, but a message of peers only is not
        # the perception feed (a peer that landed must not end the mission)
        self.peer_ids: frozenset[str] = frozenset()

    def waiting(self) -> int:
        return len(self.receiver.queue)

    def discard_waiting(self) -> int:
        """Drop every waiting datagram unread (e.g. before the flight). Returns how many."""
        return self.receiver.queue.clear()

    def process(self, budget_s: float, now_unix: Callable[[], float] = time.time) -> int:
        """Decode waiting datagrams for at most budget_s seconds. Returns tracks accepted."""
        queue = self.receiver.queue
        c = self.counters
        accepted = 0
        start = time.perf_counter()
        while True:
            item = queue.pop()
            if item is None:
                break
            data, arrival = item
            try:
                tracks = decode_message(data)
            except TrackError as exc:
                c[f"drop_{exc.reason}"] += 1
                c["dropped"] += 1
                if c["dropped"] <= 5 or c["dropped"] % 1000 == 0:
                    log.warning("track datagram dropped (%d so far): %s", c["dropped"], exc)
                if time.perf_counter() - start > budget_s:
                    break
                continue
            now = now_unix()
            n_ok = 0
            n_clock = 0  # tracks refused for their time stamp
            for tr in tracks:
                if tr.stamp > now + self.max_future:
                    c["drop_future"] += 1
                    n_clock += 1
                    continue
                if now - tr.stamp > self.max_age:
                    c["drop_stale"] += 1
                    n_clock += 1
                    continue
                outcome = self.table.ingest(tr)
                if outcome == tracking.OUT_OF_ORDER:
                    c["drop_out_of_order"] += 1
                    continue
                if outcome == tracking.TABLE_FULL:
                    c["drop_table_full"] += 1
                    continue
                if outcome == tracking.EVICTED:
                    c["evicted"] += 1
                n_ok += 1
                if self.on_track is not None:
                    self.on_track(tr, arrival)
            c["messages_ok"] += 1
            c["tracks_ok"] += n_ok
            peers_only = bool(tracks) and all(tr.id in self.peer_ids for tr in tracks)
            if not peers_only:
                self.last_heard = (arrival if self.last_heard is None
                                   else max(self.last_heard, arrival))
            if not tracks:  # a heartbeat: its own stamp must be current
                stamp = getattr(tracks, "stamp", now)
                if stamp > now + self.max_future:
                    c["heartbeat_future"] += 1
                    n_clock = 1
                elif now - stamp > self.max_age:
                    c["heartbeat_stale"] += 1
                    n_clock = 1
            if n_clock < max(len(tracks), 1) and not peers_only:
                # a message whose every track (or whose heartbeat stamp) is stale or from the
                # future (a replay, a sender's clock off) does not count as a live feed: the
                # service would fly blind
                self.last_ok = arrival if self.last_ok is None else max(self.last_ok, arrival)
            accepted += n_ok
            if n_ok:
                self._pending.append(arrival)
            if time.perf_counter() - start > budget_s:
                break
        return accepted

    def answered(self) -> list[float]:
        """Arrival times (UNIX s) of datagrams taken in since the last call; clears them."""
        out = list(self._pending)
        self._pending.clear()
        return out

    def has_unanswered(self) -> bool:
        return bool(self._pending)
