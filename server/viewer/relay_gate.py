"""viser's own listener answers the `/viewer/ws` relay and nothing else.

viser checks no Origin, Host or token: a page that finds its loopback port (an ephemeral one, found
by `no-cors` probes in minutes) would get the whole scene and the live camera. So the relay opens
each upstream socket itself and registers its local port here before the handshake; viser's
connection callback, which runs before viser sends a connection anything, closes every connection
that is not from one of those sockets (the kernel gives a (127.0.0.1, port) pair to one socket at a
time, so no other client can present it). Whatever its Origin, a direct client gets no message.

Also here: the client messages the relay forwards (`FORWARDED`, what a view sends: its camera and
size, its panel's controls, the splat stream's localStorage answer), and viser's share-URL
handlers, unregistered at start-up (a `ShareUrlRequest` opens a public tunnel to the 3D view).
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading

import msgspec
import viser
from viser import _messages as viser_messages

log = logging.getLogger(__name__)

# Client → server message types a view needs; the relay drops every other one (ShareUrlRequest and
# ShareUrlDisconnect included), so no view, token or not, reaches the rest of viser's handlers.
FORWARDED = frozenset({
    "ViewerCameraMessage",  # the view's camera, its image size and field of view
    "GuiUpdateMessage",  # the view's panel controls (the camera dropdown)
    "LocalStorageGetItemResponseMessage",  # the splat stream asks whether this browser has the scene
})
SHARE_MESSAGES = (viser_messages.ShareUrlRequest, viser_messages.ShareUrlDisconnect)


class _MessageType(msgspec.Struct):
    type: str


_decode_type = msgspec.msgpack.Decoder(_MessageType).decode


def message_type(data: bytes | str) -> str | None:
    """The `type` of a viser client message (one msgpack map), None when it is not one."""
    if not isinstance(data, bytes):
        return None
    try:
        return _decode_type(data).type
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None


class RelayGate:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._relay_ports: set[int] = set()
        self._server: viser.ViserServer | None = None

    def install(self, server: viser.ViserServer) -> None:
        """Guard `server`'s listener; call right after it starts, before any relay connects."""
        self._server = server
        websock = server._websock_server  # noqa: SLF001 (viser 1.1 has no public connection hook)
        websock.on_client_connect(self._check_connection)
        for message_cls in SHARE_MESSAGES:
            websock.unregister_handler(message_cls)

    async def open_socket(self, port: int) -> tuple[socket.socket, int]:
        """A socket connected to viser on loopback `port`, registered as the relay's, and its own
        port (pass it to `release` once the connection is over)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        own_port = None
        try:
            sock.bind(("127.0.0.1", 0))
            own_port = sock.getsockname()[1]
            with self._lock:
                self._relay_ports.add(own_port)
            await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", port))
        except BaseException:
            sock.close()
            if own_port is not None:
                self.release(own_port)
            raise
        return sock, own_port

    def release(self, own_port: int) -> None:
        """The relay's socket from `own_port` is closed: a later connection from it is not ours."""
        with self._lock:
            self._relay_ports.discard(own_port)

    async def _check_connection(self, connection) -> None:
        """viser's connect callback (on its loop, awaited before it sends anything)."""
        websock = self._server._websock_server  # noqa: SLF001
        live = websock._live_connections.get(connection.client_id)  # noqa: SLF001
        if live is None:
            return
        host, port = live.remote_address[:2]
        with self._lock:
            ours = host == "127.0.0.1" and port in self._relay_ports
        if not ours:
            log.warning("a direct connection to the 3D view's own port from %s:%d refused (only /viewer/ws may)",
                        host, port)
            await live.close(code=1008, reason="connect through /viewer/ws")
