"""TCP pacing for a websocket: the kernel spreads a connection's bytes at a set rate.

A 3D view's scene is one message of megabytes, and a live cloud is tens of kilobytes each frame.
Written at once, TCP sends them as fast as its window lets, and on a slow link they fill the
bottleneck's queue, which the console's teleop socket shares: every command's ack waits behind
them (bench_remote_link: command RTT p99 ~240 ms while a scene loaded over 20 Mbit/s, 50 ms).
Paced below the link rate (`SO_MAX_PACING_RATE`, Linux TCP's own pacing since 4.13, whatever the
qdisc), the same bytes leave evenly, the queue stays short and the acks pass.

uvicorn gives the app no socket, so `PacedWebSocketsProtocol` (uvicorn's own websocket protocol)
offers each connection's `SocketPacing` to the app as the ASGI extension `PACING_EXTENSION`;
`pacing_of(websocket)` finds it. Where the platform has no such option, or the socket refuses it,
a connection is simply not paced. An HTTP body (the headset page's scene file) is paced by the
app instead (`paced_chunks`): small chunks, each when its share of the rate is due.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import struct
import sys

from collections.abc import AsyncIterator

from starlette.websockets import WebSocket
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

log = logging.getLogger(__name__)

PACING_EXTENSION = "rf.socket_pacing"
# <asm-generic/socket.h>; Python's socket module does not name it.
SO_MAX_PACING_RATE = getattr(socket, "SO_MAX_PACING_RATE", 47)
UNPACED = 0xFFFF_FFFF  # the kernel's "no limit" for the 32-bit option (bytes/s)


class SocketPacing:
    """The pacing rate of one TCP connection, bytes a second (None: not paced)."""

    def __init__(self, sock) -> None:
        self._socket = sock  # asyncio's TransportSocket: setsockopt only
        self.bytes_per_s: float | None = None
        self._broken = False

    def set(self, bytes_per_s: float | None) -> None:
        """Pace at `bytes_per_s` (None or inf: no limit); a repeated rate costs nothing."""
        if bytes_per_s is not None and math.isinf(bytes_per_s):
            bytes_per_s = None
        if self._broken or bytes_per_s == self.bytes_per_s:
            return
        value = UNPACED if bytes_per_s is None else max(1, min(int(bytes_per_s), UNPACED - 1))
        try:
            self._socket.setsockopt(socket.SOL_SOCKET, SO_MAX_PACING_RATE, struct.pack("I", value))
        except OSError as exc:  # a closed socket, or a kernel without the option
            self._broken = True
            log.info("websocket not paced: %s", exc)
            return
        self.bytes_per_s = bytes_per_s


class PacedWebSocketsProtocol(WebSocketsSansIOProtocol):
    """uvicorn's websocket protocol, offering each connection's `SocketPacing` to the app."""

    def handle_connect(self, event) -> None:
        super().handle_connect(event)
        scope = getattr(self, "scope", None)  # unset when the handshake was refused
        sock = self.transport.get_extra_info("socket")
        if scope is not None and sock is not None and sock.family in (socket.AF_INET, socket.AF_INET6):
            scope["extensions"][PACING_EXTENSION] = SocketPacing(sock)


def pacing_of(websocket: WebSocket) -> SocketPacing | None:
    """This websocket's pacing, where the server runs `PacedWebSocketsProtocol` on Linux."""
    if not sys.platform.startswith("linux"):
        return None
    return (websocket.scope.get("extensions") or {}).get(PACING_EXTENSION)


async def paced_chunks(data: bytes, bytes_per_s: float, chunk_bytes: int = 16_384) -> AsyncIterator[bytes]:
    """`data` in `chunk_bytes` pieces, on average no faster than `bytes_per_s` (a piece leaves at
    line rate: 16 kB is 6.5 ms of a 20 Mbit/s link, all a command may wait behind it)."""
    loop = asyncio.get_running_loop()
    start_s = loop.time()
    for offset in range(0, len(data), chunk_bytes):
        wait_s = start_s + offset / bytes_per_s - loop.time()
        if wait_s > 0:
            await asyncio.sleep(wait_s)
        yield data[offset:offset + chunk_bytes]
