"""The live view: a Foxglove WebSocket server on loopback (the `foxglove-sdk` package,
protocol `foxglove.sdk.v1`) carrying the flight log's channels (mcaplog.CHANNELS: state,
command, decision, obstacles, tracks, events, the scene) as they are written.

One view per process, like the SDK's own global context: the command layer starts it
(`serve`) before the flight and stops it after; every McapLog made while it serves
publishes each message to it as well (`active`), and the simulator paces itself to real
time while one is serving. Nothing here is imported, and the SDK is not loaded, unless
a view is started. A client that connects late still gets the latched channels (the
global and local trajectories, sent only when they change): they are sent again every
LATCH_S s.
"""

from __future__ import annotations

import threading
import time
from typing import Any

HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
LATCHED = ("/scene/global", "/scene/local")
LATCH_S = 2.0  # s between repeats of the latched channels


class LiveViewError(RuntimeError):
    """The live view could not start (the SDK is missing, the port is taken)."""


class LiveView:
    """A running Foxglove WebSocket server with one channel per flight-log topic.

    channels: topic -> (schema name, JSON schema bytes), as mcaplog.CHANNELS."""

    def __init__(self, port: int, channels: dict[str, tuple[str, bytes]],
                 host: str = HOST) -> None:
        try:
            import foxglove
        except ImportError:
            raise LiveViewError("needs the foxglove-sdk package "
                                "(pip install 'vosc-mission[live]')") from None
        self._ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="vosc-mission", host=host, port=port,
                                                context=self._ctx)
        except Exception as exc:  # the SDK raises RuntimeError for a taken port
            raise LiveViewError(f"cannot serve on {host}:{port} ({exc})") from None
        self.host, self.port = host, int(self.server.port)
        self._channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(
                name=name, encoding="jsonschema", data=schema), message_encoding="json",
                context=self._ctx)
            for topic, (name, schema) in channels.items()}
        self._latched: dict[str, bytes] = {}
        self._next_latch = 0.0
        self._lock = threading.Lock()
        self.published = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Send one JSON-encoded message on `topic` (any thread; cheap when nobody listens)."""
        ch = self._channels.get(topic)
        if ch is None:
            return
        ch.log(data, log_time=log_time_ns)
        self.published += 1
        now = time.monotonic()
        with self._lock:
            if topic in LATCHED:
                self._latched[topic] = data
            if now < self._next_latch:
                return
            self._next_latch = now + LATCH_S
            again = [(t, d) for t, d in self._latched.items() if t != topic]
        for t, d in again:
            self._channels[t].log(d, log_time=log_time_ns)

    def close(self) -> None:
        self.server.stop()
        for ch in self._channels.values():
            ch.close()


_active: LiveView | None = None


def serve(channels: dict[str, tuple[str, bytes]], port: int = DEFAULT_PORT,
          host: str = HOST) -> LiveView:
    """Start the process's live view on host:port (0: a free port) with `channels`
    (mcaplog.CHANNELS). Raises LiveViewError."""
    global _active
    if _active is not None:
        raise LiveViewError(f"a live view already serves on {_active.url}")
    _active = LiveView(port, channels, host)
    return _active


def active() -> LiveView | None:
    """The process's live view, or None when none is serving."""
    return _active


def stop() -> None:
    """Stop the process's live view (nothing when none serves)."""
    global _active
    view, _active = _active, None
    if view is not None:
        view.close()


def publisher() -> Any:
    """`publish` of the serving live view, or None."""
    return None if _active is None else _active.publish
