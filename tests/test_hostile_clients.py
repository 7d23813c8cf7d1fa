"""Slow and hostile websocket clients, as an attacker would be: real sockets to a real server.

- Clients that never read are cut off within `ws_ping_interval_s + ws_ping_timeout_s` (the
  documented 5 + 5 s, the defaults), whatever the route, with a bounded send queue meanwhile; a
  lease holder that stops reading but keeps sending loses the lease and the robot stops.
- Malformed frames (binary, 100k-deep JSON, 5000-digit integers, invalid UTF-8) get an error reply
  or a clean close, and the server logs no traceback.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import math
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest
import viser.transforms as vtf
import websockets

from rf.config import parse_config
from rf.fusion.live_cloud import LiveCloud
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.routes.ws_frames import BadFrame, parse_json
from server.threaded import ThreadedServer
from server.ws_protocol import bytes_acked
from support import wait_for
from test_server_api import REPO, SIM_CONFIG

TCP_STATES_CLOSED = {7, 8}  # TCP_CLOSE (reset by the server), TCP_CLOSE_WAIT (the server's FIN)
SLACK_S = 3.0  # scheduling on a loaded 2-core machine


class LogRecords(logging.Handler):
    """Every record of the server's loggers (uvicorn's own do not reach the root logger)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []
        self._loggers = [logging.getLogger(name) for name in ("", "uvicorn", "uvicorn.error", "server", "rf")]

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> "LogRecords":
        for logger in self._loggers:
            logger.addHandler(self)
        return self

    def __exit__(self, *exc) -> None:
        for logger in self._loggers:
            logger.removeHandler(self)

    def tracebacks(self) -> list[str]:
        return [f"{r.name}: {r.getMessage()}" for r in self.records if r.exc_info or "Traceback" in r.getMessage()]


@pytest.fixture(scope="module")
def served():
    """The simulator behind a real server at the default keepalive (5 + 5 s), and a feed of live
    clouds into the runtime (what the fusion worker publishes) so that live-points clients get data."""
    config = parse_config(SIM_CONFIG, REPO / "configs")
    assert (config.server.ws_ping_interval_s, config.server.ws_ping_timeout_s) == (5.0, 5.0)  # README's figure
    s = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    stop = threading.Event()
    rng = np.random.default_rng(0)
    points = rng.uniform(-2, 2, (20_000, 3)).astype(np.float32)
    colors = rng.integers(0, 255, (20_000, 3), dtype=np.uint8)

    def feed() -> None:
        while not stop.wait(0.1):
            s.runtime.clouds.publish(LiveCloud(points, colors, np.zeros(len(points), np.uint8), time.time(), 0.01,
                                               {}, vtf.SE3.identity()))

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    yield s
    stop.set()
    feeder.join()
    s.close()


def port_of(served) -> int:
    return int(served.url.rsplit(":", 1)[1])


def never_reading_socket(port: int, path: str, subprotocol: str | None = None) -> socket.socket:
    """A websocket opened by hand that never reads anything, not even the handshake's answer."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before connect: a small window
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    offer = f"Sec-WebSocket-Protocol: {subprotocol}\r\n" if subprotocol else ""
    sock.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n{offer}\r\n").encode())
    return sock


def tcp_state(sock: socket.socket) -> int:
    return sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 8)[0]


def close_times(socks: list[socket.socket], opened_s: float, deadline_s: float) -> dict[int, float]:
    """{index: seconds after `opened_s` at which the server had closed that socket}, watched until
    every socket is closed or `deadline_s` after `opened_s` (the sockets themselves are left open)."""
    closed_at: dict[int, float] = {}
    while len(closed_at) < len(socks) and time.monotonic() - opened_s < deadline_s:
        for i, sock in enumerate(socks):
            if i not in closed_at and tcp_state(sock) in TCP_STATES_CLOSED:
                closed_at[i] = time.monotonic() - opened_s
        time.sleep(0.05)
    return closed_at


def client_frame(opcode: int, payload: bytes) -> bytes:
    """One masked client frame (RFC 6455 §5.2)."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode]) + (bytes([0x80 | n]) if n < 126 else
                                     bytes([0x80 | 126]) + struct.pack("!H", n) if n < 65536 else
                                     bytes([0x80 | 127]) + struct.pack("!Q", n))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def ws_connections(served) -> list:
    return [c for c in list(served.server.server_state.connections) if hasattr(c, "conn")]


# ----------------------------------------------------------------------------- non-reading clients
def test_fifty_non_reading_live_points_clients_are_all_closed_within_the_keepalive(served) -> None:
    config = served.runtime.config.server
    limit_s = config.ws_ping_interval_s + config.ws_ping_timeout_s
    before = len(ws_connections(served))
    with LogRecords() as logs:
        opened_s = time.monotonic()
        socks = [never_reading_socket(port_of(served), "/api/v1/live/points") for _ in range(50)]
        try:
            wait_for(lambda: len(ws_connections(served)) >= before + 50, 10, "50 accepted connections")
            time.sleep(2.0)  # clouds flow; their buffers fill
            # The send queue stays bounded: the transport's high-water mark plus one cloud message.
            queued = [c.transport.get_write_buffer_size() for c in ws_connections(served)]
            assert max(queued) <= 64 * 1024 + 20_000 * 8 + 1024, max(queued)
            closed_at = close_times(socks, opened_s, limit_s + 20)
        finally:
            for sock in socks:
                sock.close()
    assert len(closed_at) == 50, f"{50 - len(closed_at)} of 50 still open after {limit_s + 20:.0f} s"
    assert max(closed_at.values()) <= limit_s + SLACK_S, sorted(closed_at.values())
    wait_for(lambda: len(ws_connections(served)) <= before, 5, "the server to drop them")
    assert not logs.tracebacks(), logs.tracebacks()


def test_a_lease_holder_that_stops_reading_but_keeps_driving_loses_the_lease_and_stops(served) -> None:
    config = served.runtime.config.server
    limit_s = config.ws_ping_interval_s + config.ws_ping_timeout_s
    arbiter = served.runtime.arbiter
    served.http.post("/api/v1/estop/reset")
    marks: dict[str, float] = {}

    async def stalled_driver() -> None:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", port_of(served)))
        ws = await websockets.connect(served.ws_url, sock=sock, ping_interval=None, max_queue=1)
        await ws.send(json.dumps({"type": "acquire", "holder": "stalled"}))
        seq = 0

        async def joy() -> None:
            nonlocal seq
            await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                      "linear": 1.0, "angular": 0.0, "deadman": True}))
            seq += 1

        try:
            while arbiter.state().command.linear_mps <= 0:  # reading still: driving
                await joy()
                await asyncio.sleep(1 / 30)
            ws.transport.pause_reading()  # from now on never read again, but keep driving
            marks["stopped_reading"] = time.monotonic()
            while time.monotonic() - marks["stopped_reading"] < limit_s + 20:
                await joy()
                await asyncio.sleep(1 / 30)
                if arbiter.lease_holder is None:
                    marks["lease_lost"] = time.monotonic()
                    await asyncio.sleep(0.5)  # the simulator's odometry settles
                    marks["pose_after_loss"] = served.runtime.pose_2d()
                    for _ in range(30):  # still sending, if the server let it
                        await joy()
                        await asyncio.sleep(1 / 30)
                    break
        except (websockets.ConnectionClosed, OSError):  # the server cut the connection
            pass
        finally:
            ws.transport.abort()
        if "lease_lost" not in marks:
            wait_for(lambda: arbiter.lease_holder is None, 5, "the lease to be released")
            marks["lease_lost"] = time.monotonic()
            time.sleep(0.5)
            marks["pose_after_loss"] = served.runtime.pose_2d()
            time.sleep(1.0)

    with LogRecords() as logs:
        asyncio.run(stalled_driver())
    held_s = marks["lease_lost"] - marks["stopped_reading"]
    assert held_s <= limit_s + SLACK_S, f"a non-reading lease holder kept the lease {held_s:.1f} s"
    assert arbiter.state().command.is_zero and arbiter.lease_holder is None
    x0, y0, yaw0 = marks["pose_after_loss"]
    x1, y1, yaw1 = served.runtime.pose_2d()
    assert math.hypot(x1 - x0, y1 - y0) < 1e-3 and abs(yaw1 - yaw0) < 1e-3, "the robot moved after the lease was lost"
    assert not logs.tracebacks(), logs.tracebacks()


def test_the_keepalive_waits_for_a_ping_queued_behind_data_the_peer_is_taking() -> None:
    """The keepalive's decision, with the kernel's figures given: a ping still queued behind data
    the peer takes at a usable rate (a slow link loading the 3D view's scene) waits on; a peer
    taking less, or one whose kernel has the ping and which does not answer, is cut."""
    from server.ws_protocol import MIN_DRAIN_BPS, ServerWebSocketProtocol

    loop = asyncio.new_event_loop()
    try:
        closed = []

        class FakeSocket:
            acked = 0

            def getsockopt(self, level, name, size):
                return bytes(120) + struct.pack("Q", self.acked) + bytes(size - 128)

            def fileno(self):
                return -1

            def setsockopt(self, *args):
                pass

        class FakeTransport:
            def __init__(self):
                self.sock = FakeSocket()

            def get_extra_info(self, name):
                return self.sock if name == "socket" else None

            def get_write_buffer_size(self):
                return 10_000_000  # a scene queued ahead of the ping

            def is_closing(self):
                return False

            def abort(self):
                closed.append(True)

            def write(self, data):
                pass

        p = ServerWebSocketProtocol.__new__(ServerWebSocketProtocol)
        p.loop, p.ping_timeout, p.close_sent, p.disconnected, p.client = loop, 5.0, False, False, None
        p.pending_ping_payload, p.pong_timer = b"1234", None
        p.transport = FakeTransport()
        p._ping_ahead = (0, 10_000_000)
        p.transport.sock.acked = int(MIN_DRAIN_BPS * 5.0) + 1  # took a scene's worth at 128 kbit/s: reading
        p.keepalive_timeout()
        assert not closed and p.pong_timer is not None  # the deadline was extended
        p.pong_timer.cancel()
        p.transport.sock.acked += int(MIN_DRAIN_BPS * 5.0) - 1  # slower than that: not reading
        p.keepalive_timeout()
        assert closed == [True]
        closed.clear()
        p.close_sent = False
        p._ping_ahead = (0, 1000)
        p.transport.sock.acked = 5000  # the ping itself reached the peer, which did not answer
        p.keepalive_timeout()
        assert closed == [True]
    finally:
        loop.close()


def test_tcp_info_reports_acknowledged_bytes() -> None:
    """The kernel figure the keepalive relies on moves with what the peer took (Linux)."""
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    peer, _ = server.accept()
    try:
        before = bytes_acked(peer)
        assert before is not None
        peer.sendall(b"x" * 10_000)
        got = 0
        while got < 10_000:
            got += len(client.recv(65536))
        wait_for(lambda: bytes_acked(peer) >= before + 10_000, 2, "the acknowledgement")
    finally:
        for s in (client, peer, server):
            s.close()


# ---------------------------------------------------------------------------------- malformed frames
MALFORMED = [
    ("binary", b"\x00\x01\x02", "binary frames are not accepted"),
    ("100k-deep JSON", "[" * 100_000, "message too long"),
    ("2000-deep JSON", "[" * 2000 + "]" * 2000, "nested too deeply"),
    ("5000-digit integer", '{"type": "joy", "seq": %s}' % ("9" * 5000), "message too long"),
    ("4000-digit seq", '{"type": "joy", "seq": %s, "client_time_ms": 1, "linear": 0, "angular": 0, "deadman": false}'
     % ("9" * 4000), "seq: Input should be less than or equal to 9007199254740991"),
    ("not JSON", "{nope", "not JSON"),
]


@pytest.mark.parametrize("path", ["/api/v1/teleop", "/api/v1/live/points?max_points=10"])
def test_malformed_frames_get_an_error_reply_and_no_traceback(served, path: str) -> None:
    async def run() -> list[dict]:
        errors = []
        async with websockets.connect(f"ws://127.0.0.1:{port_of(served)}{path}", max_size=None) as ws:
            for name, frame, _ in MALFORMED:
                await ws.send(frame)
                while True:
                    reply = await asyncio.wait_for(ws.recv(), 10)
                    if isinstance(reply, str) and json.loads(reply).get("type") == "error":
                        errors.append(json.loads(reply)["error"])
                        break
            await ws.send(json.dumps({"type": "ping", "seq": 1}) if "teleop" in path else json.dumps({"max_points": 5}))
        return errors

    with LogRecords() as logs:
        errors = asyncio.run(run())
    for (name, _, expected), error in zip(MALFORMED, errors, strict=True):
        if "live/points" in path and name == "4000-digit seq":
            assert "max_points" in error, error  # parsed, then refused as a budget
        else:
            assert expected in error, (name, error)
    assert not logs.tracebacks(), logs.tracebacks()


@pytest.mark.parametrize("path", ["/api/v1/teleop", "/api/v1/live/points"])
def test_invalid_utf8_text_is_a_clean_close_without_a_traceback(served, path: str) -> None:
    with LogRecords() as logs:
        sock = socket.create_connection(("127.0.0.1", port_of(served)))
        sock.settimeout(10)
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        received = b""
        while b"\r\n\r\n" not in received:
            received += sock.recv(65536)
        assert received.startswith(b"HTTP/1.1 101")
        sock.sendall(client_frame(0x1, b'{"type": "\xff\xfe"}'))
        try:
            while chunk := sock.recv(65536):  # until the server closes
                received += chunk
        except (ConnectionResetError, TimeoutError):
            pass
        finally:
            sock.close()
        time.sleep(0.5)
    assert b"\x88" in received, "no close frame"  # a close (1007), not a dropped connection
    assert not logs.tracebacks(), logs.tracebacks()


def test_parse_json_names_each_problem() -> None:
    assert parse_json('{"a": 1}') == {"a": 1}
    with pytest.raises(BadFrame, match="message too long: 5001 characters"):
        parse_json("1" * 5001)
    with pytest.raises(BadFrame, match="nested too deeply"):
        parse_json("[" * 2000 + "]" * 2000)
    with pytest.raises(BadFrame, match="Exceeds the limit"):
        parse_json("9" * 5000, max_chars=10_000)
    with pytest.raises(BadFrame, match="not JSON: Expecting value"):
        parse_json("")


def test_non_reading_3d_views_are_closed_within_the_keepalive() -> None:
    """/viewer/ws relays viser's messages (the scene, twin poses at 30 Hz): a browser that never
    reads them is cut off like any other websocket client, and its relay to viser ends."""
    from server.threaded import free_port

    config = parse_config({**SIM_CONFIG, "scene": {"enabled": True}, "server": {"viser_port": free_port()}},
                          REPO / "configs")  # the sim maze's splats: megabytes to hold up
    s = ThreadedServer(Runtime(config, with_viewer=True), AuthPolicy(None, loopback=True))
    try:
        limit_s = config.server.ws_ping_interval_s + config.server.ws_ping_timeout_s
        with LogRecords() as logs:
            opened_s = time.monotonic()
            socks = [never_reading_socket(port_of(s), "/viewer/ws") for _ in range(5)]
            try:
                wait_for(lambda: len(ws_connections(s)) >= 5, 10, "5 accepted 3D views")
                closed_at = close_times(socks, opened_s, limit_s + 20)
            finally:
                for sock in socks:
                    sock.close()
        assert len(closed_at) == 5, f"{5 - len(closed_at)} of 5 still open after {limit_s + 20:.0f} s"
        assert max(closed_at.values()) <= limit_s + SLACK_S, sorted(closed_at.values())
        wait_for(lambda: not ws_connections(s), 5, "the server to drop them")
        wait_for(lambda: not s.runtime.viewer.clients(), 10, "viser to drop their relays")
        assert not logs.tracebacks(), logs.tracebacks()
    finally:
        s.close()
