"""The live Foxglove server (`--foxglove`) under the app's rules, tried from outside.

foxglove-sdk's own listener checks no Origin: it must be out of a page's reach (a port Chromium
refuses to connect to), and `/api/v1/foxglove` must refuse a foreign Origin and, where a token
is set, a client without it, while the right client gets the channels.
"""

from __future__ import annotations

import asyncio
import json
import os
import time

import pytest
import websockets

from conftest import require
from rf.config import parse_config
from server.auth import AuthPolicy
from server.recording import BROWSER_BLOCKED_PORTS
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import wait_for
from test_console_browser import CHROMIUM, CHROMIUM_ARGS
from test_hostile_clients import SLACK_S, client_frame, close_times, never_reading_socket, port_of
from test_server_api import REPO, SIM_CONFIG

EVIL = "http://evil.example"
TOKEN = "s3cret-token"


def serve(token: str | None) -> ThreadedServer:
    config = parse_config({**SIM_CONFIG, "record": {"foxglove_port": 0}}, REPO / "configs")
    return ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(token, loopback=True))


@pytest.fixture(scope="module")
def served():
    s = serve(None)
    yield s
    s.close()


@pytest.fixture(scope="module")
def guarded():
    s = serve(TOKEN)
    yield s
    s.close()


def foxglove_url(server: ThreadedServer, query: str = "") -> str:
    return server.url.replace("http", "ws") + "/api/v1/foxglove" + query


async def _advertised(url: str, subprotocol: str = "foxglove.sdk.v1", **kwargs) -> int | set[str]:
    """The topics a Foxglove client is advertised, or the HTTP status its handshake was refused with."""
    try:
        async with websockets.connect(url, subprotocols=[subprotocol], open_timeout=10, **kwargs) as ws:
            assert ws.subprotocol == subprotocol
            while True:
                message = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(message, str) and (parsed := json.loads(message))["op"] == "advertise":
                    return {c["topic"] for c in parsed["channels"]}
    except websockets.InvalidStatus as exc:
        return exc.response.status_code


def advertised(*args, **kwargs):
    return asyncio.run(_advertised(*args, **kwargs))


def test_the_sdk_listens_on_loopback_where_no_browser_connects(served) -> None:
    assert served.runtime.foxglove.port in BROWSER_BLOCKED_PORTS


def test_a_page_cannot_reach_the_sdk_port_directly(served) -> None:
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    probe = """(url) => new Promise((done) => {
        const ws = new WebSocket(url);
        ws.onopen = () => done("open"); ws.onerror = () => done("refused");
        setTimeout(() => done("timeout"), 5000); })"""
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(served.url + "/api/v1/state")  # any page of some origin
        direct = page.evaluate(probe, f"ws://127.0.0.1:{served.runtime.foxglove.port}")
        browser.close()
    assert direct == "refused"


def test_a_foreign_origin_is_refused_and_the_right_client_gets_the_channels(served) -> None:
    assert advertised(foxglove_url(served), origin=EVIL) == 403
    assert advertised(foxglove_url(served), origin="null") == 403
    topics = advertised(foxglove_url(served), origin=served.url)  # a page of the server's own origin
    assert {"/odom", "/tf"} <= topics
    assert {"/odom", "/tf"} <= advertised(foxglove_url(served), subprotocol="foxglove.websocket.v1")  # Foxglove app


def test_with_a_token_set_foxglove_needs_it(guarded) -> None:
    assert advertised(foxglove_url(guarded)) == 401
    assert advertised(foxglove_url(guarded, "?token=guess")) == 401
    assert {"/odom", "/tf"} <= advertised(foxglove_url(guarded, "?token=" + TOKEN))
    assert {"/odom", "/tf"} <= advertised(foxglove_url(guarded), additional_headers={"Authorization": f"Bearer {TOKEN}"})


def connections_to(port: int) -> int:
    """Established TCP connections to 127.0.0.1:`port` (their client ends: the relay's upstreams)."""
    count = 0
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        remote, state = line.split()[2], line.split()[3]
        count += remote == f"0100007F:{port:04X}" and state == "01"
    return count


def test_a_client_that_stops_reading_is_cut_off_and_its_upstream_closed(served) -> None:
    """A Foxglove client that subscribes to everything and then never reads (not even pings): the
    server cuts it off within the keepalive, and the relay closes its connection to foxglove-sdk,
    which would otherwise go on queueing the channels for nobody."""
    require("/proc/net/tcp", os.path.exists("/proc/net/tcp"), "Linux: the relay's upstream is counted there")
    config, sdk_port = served.runtime.config.server, served.runtime.foxglove.port
    limit_s = config.ws_ping_interval_s + config.ws_ping_timeout_s
    before = connections_to(sdk_port)
    opened_s = time.monotonic()
    sock = never_reading_socket(port_of(served), "/api/v1/foxglove", subprotocol="foxglove.sdk.v1")
    try:
        wait_for(lambda: connections_to(sdk_port) == before + 1, 10, "the relay's upstream connection")
        subscribe = {"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in range(1, 33)]}
        sock.sendall(client_frame(0x1, json.dumps(subscribe).encode()))  # the SDK numbers channels from 1
        closed_at = close_times([sock], opened_s, limit_s + 20)
    finally:
        sock.close()
    assert closed_at and closed_at[0] <= limit_s + SLACK_S, closed_at
    wait_for(lambda: connections_to(sdk_port) == before, 5, "the relay's upstream connection to close")
