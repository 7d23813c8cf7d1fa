"""/api/v1/foxglove: the live Foxglove server (`rf serve --foxglove`), under the app's own rules.

foxglove-sdk's websocket server has no hook for Origin, Host or a token, so it listens on loopback
on a port browsers refuse to connect to (`server.recording.BROWSER_BLOCKED_PORTS`), and clients
reach it here: the browser guard checks Host and Origin (Foxglove's web app must be in
`server.allowed_origins`), the token gate the token where one is set (`?token=` or a Bearer
header; `server.open_viewing` lets it watch without), like any other websocket of the app. Each
client gets its own upstream connection; messages are relayed as they are, both ways. Both names
of the protocol are accepted: `foxglove.sdk.v1` (foxglove-sdk ≥ 0.x) and `foxglove.websocket.v1`.
"""

from __future__ import annotations

import asyncio
import logging

import websockets
from fastapi import APIRouter, WebSocket

from server.routes.ws_relay import CLOSED, close_browser, from_browser, relay, send_to_browser

log = logging.getLogger(__name__)
router = APIRouter(include_in_schema=False)
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
SEND_TIMEOUT_S = 10.0  # a client not reading for this long is disconnected
MAX_MESSAGE_BYTES = 64 * 1024 * 1024  # a colour frame or a fused cloud is one message


@router.websocket("/api/v1/foxglove")
async def foxglove_socket(websocket: WebSocket) -> None:
    port = websocket.app.state.runtime.foxglove.port
    if port is None:
        await websocket.close(code=1013, reason="this server runs without --foxglove")
        return
    offered = [p for p in websocket.scope.get("subprotocols", []) if p in SUBPROTOCOLS]
    if not offered:
        await websocket.close(code=1002, reason="offer the subprotocol foxglove.sdk.v1 or foxglove.websocket.v1")
        return
    try:
        upstream = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=list(SUBPROTOCOLS),
                                            max_size=MAX_MESSAGE_BYTES, compression=None, open_timeout=5.0,
                                            ping_interval=None)
    except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
        log.warning("Foxglove live server unreachable on loopback port %d: %s", port, exc)
        await websocket.close(code=1011, reason="the Foxglove live server is not reachable")
        return
    await websocket.accept(subprotocol=upstream.subprotocol if upstream.subprotocol in offered else offered[0])
    try:
        await relay(upstream, _to_client(upstream, websocket), _to_server(websocket, upstream))
    finally:
        await close_browser(websocket)


async def _to_client(upstream, websocket: WebSocket) -> None:
    try:
        async for message in upstream:
            await asyncio.wait_for(send_to_browser(websocket, message), timeout=SEND_TIMEOUT_S)
    except TimeoutError:
        log.warning("a Foxglove client stopped reading: disconnected")
    except CLOSED:
        pass


async def _to_server(websocket: WebSocket, upstream) -> None:
    try:
        while (message := await from_browser(websocket)) is not None:
            await upstream.send(message)
    except CLOSED:
        pass
