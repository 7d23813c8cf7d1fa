"""TCP pacing of websockets (server.pacing): the kernel option on real sockets, and uvicorn's
protocol offering it to a route."""

from __future__ import annotations

import asyncio
import socket
import struct
import sys
import threading
import time

import pytest
import uvicorn
import websockets
from fastapi import FastAPI, WebSocket

from server.pacing import SO_MAX_PACING_RATE, UNPACED, PacedWebSocketsProtocol, SocketPacing, paced_chunks, pacing_of
from server.threaded import free_port

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_MAX_PACING_RATE is Linux's")


def rate_of(sock: socket.socket) -> int:
    return struct.unpack("I", sock.getsockopt(socket.SOL_SOCKET, SO_MAX_PACING_RATE, 4))[0]


@pytest.fixture
def connected():
    listener = socket.create_server(("127.0.0.1", 0))
    sender = socket.create_connection(listener.getsockname())
    receiver, _ = listener.accept()
    yield sender, receiver
    for s in (sender, receiver, listener):
        s.close()


def test_a_rate_is_set_changed_and_lifted(connected) -> None:
    sender, _ = connected
    pacing = SocketPacing(sender)
    assert rate_of(sender) == UNPACED
    pacing.set(1_500_000.0)
    assert rate_of(sender) == 1_500_000 and pacing.bytes_per_s == 1_500_000.0
    pacing.set(250_000.0)
    assert rate_of(sender) == 250_000
    pacing.set(float("inf"))
    assert rate_of(sender) == UNPACED and pacing.bytes_per_s is None


def test_a_paced_socket_sends_no_faster_than_its_rate(connected) -> None:
    """1 MB at 1 MB/s: ~0.6 s here (the first window's 64 kB segments leave at once), against ~1 ms
    unpaced."""
    sender, receiver = connected
    SocketPacing(sender).set(1_000_000.0)
    payload = b"x" * 1_000_000
    threading.Thread(target=sender.sendall, args=(payload,), daemon=True).start()
    start, got = time.monotonic(), 0
    while got < len(payload):
        got += len(receiver.recv(1 << 20))
    assert time.monotonic() - start > 0.3


def test_a_closed_socket_is_left_unpaced_without_an_error(connected) -> None:
    sender, _ = connected
    pacing = SocketPacing(sender)
    sender.close()
    pacing.set(1_000_000.0)  # logs, does not raise
    assert pacing.bytes_per_s is None
    pacing.set(2_000_000.0)  # and does not try again


def test_uvicorn_offers_each_websocket_its_pacing() -> None:
    """A route finds its connection's pacing and the rate lands on the server's socket."""
    app = FastAPI()

    @app.websocket("/ws")
    async def route(websocket: WebSocket) -> None:
        await websocket.accept()
        pacing = pacing_of(websocket)
        pacing.set(3_000_000.0)
        await websocket.send_json({"rate": rate_of(pacing._socket)})
        await websocket.close()

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, ws=PacedWebSocketsProtocol,
                                           log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        while not server.started:
            time.sleep(0.02)

        async def ask() -> str:
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws") as ws:
                return await ws.recv()

        assert asyncio.run(ask()) == '{"rate":3000000}'
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def test_paced_chunks_keep_every_byte_and_their_rate() -> None:
    data = bytes(range(256)) * 800  # 204.8 kB

    async def collect() -> tuple[bytes, float]:
        start = time.monotonic()
        chunks = [c async for c in paced_chunks(data, 1_000_000.0, chunk_bytes=16_384)]
        return b"".join(chunks), time.monotonic() - start

    joined, elapsed_s = asyncio.run(collect())
    assert joined == data
    assert elapsed_s >= (len(data) - 16_384) / 1_000_000.0 - 0.005  # the last chunk leaves at its due time
