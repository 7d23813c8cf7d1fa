"""The websocket protocol the server runs: uvicorn's, paced (`server.pacing`), and cutting off
clients that stop reading within `ws_ping_interval_s + ws_ping_timeout_s`.

uvicorn's own keepalive does not: when a ping goes unanswered it *closes* the transport, and
asyncio's close waits to flush what is buffered first — for ever, when the peer never reads. The
socket, its megabytes of send queue, the app's handler (and a teleop client's lease) stayed alive
(44 of 50 non-reading live-points clients still connected after 91 s). Here:

- an unanswered ping aborts the connection (RST, `SO_LINGER` 0: the kernel drops the send queue
  at once), so the app sees the disconnect and releases what the client held;
- unless the ping is still queued behind data the peer *is* taking (a 3D view loading a 23 MB
  scene over a slow link): the ping cannot be answered before the data ahead of it arrives. While
  the bytes the peer acknowledged (Linux `TCP_INFO.tcpi_bytes_acked`) have not reached the ping,
  and grew by at least `MIN_DRAIN_BPS` over the timeout, the deadline is extended by another
  `ws_ping_timeout_s`; a peer whose kernel holds the ping but which does not answer, or which takes
  less than that, is cut. Where the kernel does not say (not Linux), the deadline is never extended;
- an unanswered ping still counts after the app started a close (uvicorn stops counting: a peer
  that does not read does not read the close either); a close the app starts gets
  `ws_ping_timeout_s` for the peer's reply (uvicorn waits 10 s, then closes, flushing for ever),
  then the connection is aborted; any other close may flush for `FLUSH_GRACE_S`, then is aborted;
- a text message that is not UTF-8 is a 1007 close with a one-line warning (uvicorn logs a
  traceback for each: a client could fill the log).

The app's sends wait while the transport holds more than its high-water mark (64 KiB), so what a
non-reading client costs is bounded: one message beyond that mark in user space, the kernel's send
buffer, for at most the keepalive's window.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct

try:
    import fcntl
except ImportError:  # not a Unix: the kernel's send queue is not asked for
    fcntl = None

from server.pacing import PacedWebSocketsProtocol

log = logging.getLogger(__name__)

MIN_DRAIN_BPS = 16_000  # a peer taking less than 128 kbit/s of what is queued to it is not reading
FLUSH_GRACE_S = 1.0  # a closing connection may flush this long; then the rest is dropped
_TCPI_BYTES_ACKED = 120  # offset of tcpi_bytes_acked (u64) in Linux's struct tcp_info (since 4.2)
_SIOCOUTQ = 0x5411  # bytes in the socket's send queue not yet acknowledged (Linux TIOCOUTQ)


def bytes_acked(sock) -> int | None:
    """Bytes of this TCP connection the peer has acknowledged, or None where the kernel does not say."""
    try:
        info = sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 192)
    except (OSError, AttributeError):
        return None
    return struct.unpack_from("Q", info, _TCPI_BYTES_ACKED)[0] if len(info) >= _TCPI_BYTES_ACKED + 8 else None


def kernel_queued(sock) -> int:
    """Bytes in the kernel's send queue not yet acknowledged (0 where it does not say)."""
    if fcntl is None:
        return 0
    try:
        return struct.unpack("i", fcntl.ioctl(sock.fileno(), _SIOCOUTQ, b"\0\0\0\0"))[0]
    except (OSError, ValueError):
        return 0


class _DeadlineClose:
    """The transport, whose `close()` becomes an abort when flushing takes over `grace_s`."""

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop, grace_s: float) -> None:
        self._transport = transport
        self._loop = loop
        self._grace_s = grace_s
        self._timer: asyncio.TimerHandle | None = None

    def close(self) -> None:
        self._transport.close()
        if self._timer is None:
            self._timer = self._loop.call_later(self._grace_s, abort_now, self._transport)

    def cancel_deadline(self) -> None:
        if self._timer is not None:
            self._timer.cancel()

    def __getattr__(self, name: str):
        return getattr(self._transport, name)


def abort_now(transport: asyncio.BaseTransport) -> None:
    """Drop the connection with a reset: nothing more is sent, the kernel frees its send queue."""
    sock = transport.get_extra_info("socket")
    if sock is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        except OSError:  # already closed
            pass
    transport.abort()


class ServerWebSocketProtocol(PacedWebSocketsProtocol):
    """uvicorn's websocket protocol, paced, with a keepalive that really cuts non-reading clients."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.ping_timeout is not None:
            self.close_timeout = self.ping_timeout  # the peer's reply to a close the app started
        self._ping_ahead: tuple[int, int] | None = None  # (acked at the ping, stream position of the ping)

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self.transport = _DeadlineClose(transport, self.loop, FLUSH_GRACE_S)  # type: ignore[assignment]

    def connection_lost(self, exc: Exception | None) -> None:
        super().connection_lost(exc)  # closes the transport: nothing left to flush, no deadline needed
        if isinstance(self.transport, _DeadlineClose):
            self.transport.cancel_deadline()

    def send_receive_event_to_app(self) -> None:
        # uvicorn logs a traceback for a text message that is not UTF-8: a client can fill the log.
        if self.curr_msg_data_type == "text":
            try:
                b"".join(self.frames).decode()
            except UnicodeDecodeError:
                self.frames = []
                log.warning("websocket client %s sent text that is not UTF-8: closed (1007)", self._peer)
                self.conn.send_close(1007, "text is not UTF-8")
                self.handle_parser_exception()
                return
        super().send_receive_event_to_app()

    @property
    def _peer(self) -> str:
        return "%s:%d" % self.client if self.client else "?"

    def send_keepalive_ping(self) -> None:
        super().send_keepalive_ping()
        sock = self.transport.get_extra_info("socket")
        acked = bytes_acked(sock) if sock is not None else None
        if acked is None:
            self._ping_ahead = None
            return
        # Everything queued now, the ping last, must reach the peer before it can answer.
        ahead = self.transport.get_write_buffer_size() + kernel_queued(sock)
        self._ping_ahead = (acked, acked + ahead)

    async def send(self, message) -> None:
        await super().send(message)
        if message["type"] == "websocket.close" and self.close_timer is not None:
            # uvicorn's timer would close (flush for ever); the peer that does not reply is cut.
            self.close_timer.cancel()
            self.close_timer = self.loop.call_later(self.close_timeout, abort_now, self._raw_transport)

    @property
    def _raw_transport(self) -> asyncio.Transport:
        return self.transport._transport if isinstance(self.transport, _DeadlineClose) else self.transport

    def keepalive_timeout(self) -> None:
        # Not skipped once a close was sent (as uvicorn does): a peer that does not read does not
        # read the close either, and the ping's deadline is what bounds how long it is kept.
        if self.disconnected:
            self.pong_timer = None
            return
        sock = self.transport.get_extra_info("socket")
        acked = bytes_acked(sock) if sock is not None else None
        if self._ping_ahead is not None and acked is not None:
            acked_before, ping_at = self._ping_ahead
            drained = acked - acked_before
            if acked < ping_at and drained >= MIN_DRAIN_BPS * self.ping_timeout:
                # Still delivering what was queued before the ping, at a usable rate: wait on.
                self._ping_ahead = (acked, ping_at)
                self.pong_timer = self.loop.call_later(self.ping_timeout, self.keepalive_timeout)
                return
        self.pong_timer = None
        self.pending_ping_payload = None
        log.warning("websocket client %s did not answer a ping within %.1f s: disconnected", self._peer,
                    self.ping_timeout)
        self.close_sent = True
        abort_now(self._raw_transport)
