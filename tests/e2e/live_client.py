"""A Foxglove WebSocket client (protocol `foxglove.sdk.v1`, the `websockets` package) for the
live view's tests and its cost measurement.

    python -m tests.e2e.live_client PORT   # subscribe to every channel until the server
                                           # goes away; prints one JSON line of counts
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import sys

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30's server speaks
MESSAGE_DATA = 0x01  # server binary opcode: u32 subscription id, u64 log time ns, payload


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _connect(port: int, deadline: float):
    """Connect once the server listens (the command starts it before loading anything)."""
    loop = asyncio.get_running_loop()
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                            max_size=None)
        except OSError:
            if loop.time() > deadline:
                raise
            await asyncio.sleep(0.1)


async def receive_scenes(port: int, topics: tuple[str, ...], want: int,
                         timeout: float) -> dict[str, list[dict]]:
    """Subscribe to `topics`; return their decoded messages once `want` of the first came."""
    deadline = asyncio.get_running_loop().time() + timeout
    ws = await _connect(port, deadline)
    try:
        assert ws.subprotocol == SUBPROTOCOL
        info = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        assert info["op"] == "serverInfo"
        channels: dict[str, dict] = {}
        while not all(t in channels for t in topics):
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        for t in topics:
            assert channels[t]["encoding"] == "json"
        assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
        sub = {i: t for i, t in enumerate(topics, start=1)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in sub.items()]}))
        got: dict[str, list[dict]] = {t: [] for t in topics}
        while len(got[topics[0]]) < want:
            left = deadline - asyncio.get_running_loop().time()
            frame = await asyncio.wait_for(ws.recv(), max(left, 0.01))
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sid, _log_ns = struct.unpack_from("<IQ", frame, 1)
                got[sub[sid]].append(json.loads(frame[13:]))
        return got
    finally:
        await ws.close()


async def count_all(port: int, timeout: float) -> dict[str, int]:
    """Subscribe to every advertised channel; count messages per topic until the server
    closes the connection (or `timeout` s without a connection)."""
    deadline = asyncio.get_running_loop().time() + timeout
    ws = await _connect(port, deadline)
    counts: dict[str, int] = {}
    subs: dict[int, str] = {}
    try:
        async for frame in ws:
            if isinstance(frame, bytes):
                if frame[0] == MESSAGE_DATA:
                    sid = struct.unpack_from("<I", frame, 1)[0]
                    counts[subs[sid]] = counts.get(subs[sid], 0) + 1
                continue
            msg = json.loads(frame)
            if msg["op"] == "advertise":
                new = [{"id": len(subs) + 1 + i, "channelId": c["id"]}
                       for i, c in enumerate(msg["channels"])]
                subs.update({s["id"]: c["topic"] for s, c in zip(new, msg["channels"],
                                                                  strict=True)})
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
    except websockets.ConnectionClosed:
        pass
    return counts


if __name__ == "__main__":
    print(json.dumps(asyncio.run(count_all(int(sys.argv[1]), 300.0))))
