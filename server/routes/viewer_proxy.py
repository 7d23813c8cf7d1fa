"""`/viewer/` and `/viewer/ws`: the viser 3D view, same origin as the console.

viser listens on loopback only (an ephemeral port by default) and checks no Origin, Host or token
of its own, so its listener answers this relay's sockets only (`server.viewer.relay_gate`).
Browsers reach it through this proxy, where the app's browser guard (Origin, Host) and token rules
apply to the 3D view exactly as to the API: a page of another origin gets no handshake, and so not
even the scene. With a token set, viewing needs it too unless `server.open_viewing` is on.

Each browser connection gets its own upstream connection to viser (viser's per-client state —
camera, follow mode, twin variant, live-cloud budget — stays per browser). What viser sends is
relayed as it is; of what the browser sends, only the message types a view needs
(`relay_gate.FORWARDED`) go on, the rest (viser's share-tunnel request among them) is dropped.
Each send to the browser is reported to that client's `ViewBudget`: how long the
network took to take it is how the live cloud learns this browser's link, and the connection is
paced to that budget (`server.pacing`): the scene, megabytes in one message, leaves no faster than
the link the budget assumes and does not fill a slow link's queue ahead of the console's
commands. While a send waits, the relay reads nothing more from viser, whose per-client buffer
keeps only the newest of each node.
A browser that stops reading is cut off after `SEND_TIMEOUT_S` instead of holding the relay (and
viser's buffers) open forever.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Callable

import pydantic
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse

from rf.fusion.view_budget import ViewBudget
from server.models import ConsoleTag
from server.pacing import pacing_of
from server.page_policy import content_security_policy, other_loopback_origin
from server.viewer.client_page import client_page
from server.viewer.relay_gate import FORWARDED, message_type
from server.routes.ws_relay import CLOSED, close_browser, from_browser, relay, send_to_browser
from server.runtime import Runtime
from server.security import is_loopback_client

log = logging.getLogger(__name__)
router = APIRouter(include_in_schema=False)

SEND_TIMEOUT_S = 10.0  # a browser not draining the 3D view for this long is disconnected...
MIN_BROWSER_BPS = 250_000  # ...plus the time a large message (the scene) takes at 2 Mbit/s
CONSOLE_TAG = pydantic.TypeAdapter(ConsoleTag)
MAX_MESSAGE_BYTES = 50 * 1024 * 1024  # viser's own limit (large scenes arrive as one message)


# viser's client unpacks itself (`server.viewer.client_page`: inline, allowed by hash) with a
# WebAssembly zstd decoder, compiles code from strings as it decodes (its message decoder: the page
# fails without 'unsafe-eval'), fetches its own data: assets (a WebAssembly module, an environment
# map) and sorts splats in WebAssembly in a blob: worker. Its UI library injects <style> elements
# at run time: inline styles are allowed on this page (a browser ignores 'unsafe-inline' next to
# a hash, so its styles are not hashed); inline scripts are not.
VISER_SCRIPT_SRC = ["'unsafe-eval'"]  # implies 'wasm-unsafe-eval'


@router.get("/viewer/")
def viewer_client(request: Request) -> HTMLResponse:
    page = client_page()
    # Framed only by this server's own console: its origin, or its other loopback name.
    console = other_loopback_origin(request.url.scheme, request.url.hostname, request.url.port)
    policy = content_security_policy(
        frame_ancestors=["'self'"] + ([console] if console else []),
        script_src=VISER_SCRIPT_SRC + page.script_hashes, style_src=["'unsafe-inline'"],
        worker_src=["'self'", "blob:"], connect_src=["data:"],
    )
    return HTMLResponse(page.html, headers={"Cache-Control": "no-store", "Content-Security-Policy": policy})


@router.websocket("/viewer/ws")
async def viewer_socket(websocket: WebSocket) -> None:
    runtime: Runtime = websocket.app.state.runtime
    viewer = runtime.viewer
    if viewer is None or viewer.server is None:
        await websocket.close(code=1013, reason="this server runs without the 3D view")
        return
    offered = list(websocket.scope.get("subprotocols", []))
    gate = viewer.relay_gate
    own_port = None
    try:
        sock, own_port = await asyncio.wait_for(gate.open_socket(viewer.port), timeout=5.0)
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{viewer.port}", sock=sock, subprotocols=offered or None, max_size=MAX_MESSAGE_BYTES,
            compression=None, open_timeout=5.0, ping_interval=None,
        )
    except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
        if own_port is not None:
            sock.close()
            gate.release(own_port)
        log.warning("3D view unreachable on loopback port %d: %s", viewer.port, exc)
        await websocket.close(code=1011, reason="the 3D view is not reachable")
        return
    await websocket.accept(subprotocol=upstream.subprotocol)
    tag = _console_tag(websocket.query_params.get("rfTag"))  # the console page holding this view, if any
    try:
        await relay(upstream, _relay_to_browser(upstream, websocket, lambda: viewer.attach_relay(own_port, tag)),
                    _relay_to_viser(websocket, upstream))
    finally:
        gate.release(own_port)  # as soon as its socket is closed
        await close_browser(websocket)


def _console_tag(value: str | None) -> str | None:
    try:
        return CONSOLE_TAG.validate_python(value) if value is not None else None
    except pydantic.ValidationError:
        return None


async def _relay_to_browser(upstream, websocket: WebSocket, find_budget: Callable[[], ViewBudget | None]) -> None:
    budget = None
    previous_bytes = 0  # a send waits for the message before it to drain
    on_loopback = is_loopback_client(websocket)
    pacing = pacing_of(websocket)
    try:
        async for message in upstream:
            if budget is None and (budget := find_budget()) is not None and on_loopback:
                budget.lift_ceiling()  # a browser on this machine: its link is memory
            send = send_to_browser(websocket, message)
            if budget is not None:
                if pacing is not None:
                    pacing.set(budget.pacing_bps())  # follows the operator's budget for this view
                budget.send_started()
            await asyncio.wait_for(send, timeout=SEND_TIMEOUT_S + previous_bytes / MIN_BROWSER_BPS)
            previous_bytes = len(message)
            if budget is not None:
                budget.send_finished(len(message))
    except TimeoutError:
        log.warning("a 3D view stopped reading: disconnected")
    except CLOSED:
        pass


async def _relay_to_viser(websocket: WebSocket, upstream) -> None:
    dropped: set[str | None] = set()  # logged once per kind and connection
    try:
        while (data := await from_browser(websocket)) is not None:
            kind = message_type(data)
            if kind not in FORWARDED:  # only what a view sends: never ShareUrlRequest (a public tunnel)
                if kind not in dropped:
                    dropped.add(kind)
                    log.info("3D view relay: dropped a %s message (not one a view sends)", kind or "non-viser")
                continue
            await upstream.send(data)
    except CLOSED:
        pass
