"""The Foxglove live port: both names of the Foxglove WebSocket protocol, relayed to foxglove-sdk.

foxglove-sdk's server accepts only the `foxglove.sdk.v1` subprotocol; older Foxglove apps and
Lichtblick offer the protocol's own name, `foxglove.websocket.v1`, and got HTTP 400. The messages
are the same protocol either way, so this listener takes a client offering either name, opens one
connection to the SDK's server (on a loopback port of its own) with `foxglove.sdk.v1`, and copies
frames both ways unchanged.
"""

from __future__ import annotations

import asyncio
import logging
import threading

import websockets
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve

log = logging.getLogger(__name__)

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")  # the SDK's name first: it is preferred
UPSTREAM_SUBPROTOCOL = "foxglove.sdk.v1"


class FoxgloveRelay:
    """Listens on `host:port` (0: any free port) and relays each client to ws://127.0.0.1:`upstream_port`."""

    def __init__(self, host: str, port: int, upstream_port: int) -> None:
        self._upstream = f"ws://127.0.0.1:{upstream_port}"
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._server = None
        self._thread = threading.Thread(target=self._run, args=(host, port), name="foxglove-relay", daemon=True)
        self._thread.start()
        self._ready.wait(10)
        if self._server is None:
            raise OSError(f"the Foxglove port {host}:{port} could not be opened")
        self.port: int = self._server.sockets[0].getsockname()[1]

    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        async def listen():
            return await serve(self._relay, host, port, subprotocols=list(SUBPROTOCOLS), max_size=None)

        try:
            self._server = self._loop.run_until_complete(listen())
        except OSError:
            log.exception("the Foxglove port %s:%d could not be opened", host, port)
            return
        finally:
            self._ready.set()
        self._loop.run_forever()

    async def _relay(self, client: ServerConnection) -> None:
        if client.subprotocol is None:  # offered neither name: not a Foxglove client
            await client.close(1002, f"offer one of the subprotocols {', '.join(SUBPROTOCOLS)}")
            return
        try:
            async with connect(self._upstream, subprotocols=[UPSTREAM_SUBPROTOCOL], max_size=None) as upstream:
                async def copy(source, sink) -> None:
                    async for frame in source:
                        await sink.send(frame)

                tasks = [asyncio.ensure_future(copy(client, upstream)), asyncio.ensure_future(copy(upstream, client))]
                _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
        except (OSError, websockets.ConnectionClosed, websockets.InvalidHandshake) as exc:
            log.info("a Foxglove client's relay ended: %s", exc)

    def close(self) -> None:
        async def stop() -> None:
            self._server.close()
            await self._server.wait_closed()

        if self._server is not None:
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(timeout=5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
