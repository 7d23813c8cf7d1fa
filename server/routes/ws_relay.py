"""Relaying one browser websocket to its own upstream websocket on loopback, both ways.

The 3D view (`server.routes.viewer_proxy`, to viser) and Foxglove live
(`server.routes.foxglove_proxy`, to foxglove-sdk's server) give each browser connection its own
upstream connection and run each direction as a task; the first to end (either side closed, a
browser that stopped reading cut off) ends the other, and the upstream is closed.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Coroutine

import websockets
from fastapi import WebSocket, WebSocketDisconnect

# Either side gone: the upstream closed, the browser disconnected, or Starlette refusing a send
# on a socket the browser already closed (RuntimeError).
CLOSED = (websockets.ConnectionClosed, WebSocketDisconnect, RuntimeError)


def send_to_browser(websocket: WebSocket, message: bytes | str) -> Awaitable[None]:
    """A binary frame for bytes, a text frame for str (as the upstream sent it)."""
    return websocket.send_bytes(message) if isinstance(message, bytes) else websocket.send_text(message)


async def from_browser(websocket: WebSocket) -> bytes | str | None:
    """The browser's next frame (binary as bytes, text as str), None once it has disconnected.
    (A coroutine, not an async generator: a relay that stops mid-way leaves nothing to finalise.)"""
    message = await websocket.receive()
    if message["type"] == "websocket.disconnect":
        return None
    data = message.get("bytes")
    return data if data is not None else message.get("text", "")


async def relay(upstream, to_browser: Coroutine, to_upstream: Coroutine) -> None:
    """Runs both directions until one ends, then cancels the other and closes `upstream`."""
    tasks = [asyncio.create_task(to_browser), asyncio.create_task(to_upstream)]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await upstream.close()


async def close_browser(websocket: WebSocket) -> None:
    try:
        await websocket.close()
    except (RuntimeError, WebSocketDisconnect):  # already closed by the browser
        pass
