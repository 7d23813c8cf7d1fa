"""Token means token: with `RF_TOKEN` (or `server.token`) set, a client without it gets nothing but
stopping, against a real uvicorn server, route by route.

The routes are enumerated from the app itself (HTTP routes with every method they answer, the
static mount, the websockets), so a route added later is tried without being named here. Only
`POST /api/v1/stop`, `POST /api/v1/estop`, the teleop socket's stop and e-stop messages and the
login link (`GET /?token=…`) work without the token; with `server.open_viewing: true` the
read-only ones (GET, the live-points and 3D-view sockets, the telemetry) do too, and nothing that
changes state.
"""

from __future__ import annotations

import asyncio
import json
import re

import httpx
import pytest
import viser
import websockets
from starlette.routing import Mount, Route, WebSocketRoute

from rf.config import parse_config
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import app_routes, wait_for
from test_server_api import REPO, SIM_CONFIG

TOKEN = "s3cret-token"
BEARER = {"Authorization": f"Bearer {TOKEN}"}
# The default robot's stop and e-stop, under /api/v1 and under its name (server.routes.robots).
OPEN = {("POST", "/api/v1/stop"), ("POST", "/api/v1/estop"),
        ("POST", "/api/v1/robots/burger/stop"), ("POST", "/api/v1/robots/burger/estop")}
TELEOP_SOCKETS = ("/api/v1/teleop", "/api/v1/robots/{robot}/teleop")
SUBPROTOCOLS = {"/viewer/ws": [f"viser-v{viser.__version__}"], "/api/v1/foxglove": ["foxglove.sdk.v1"]}


def serve(open_viewing: bool) -> ThreadedServer:
    config = parse_config({**SIM_CONFIG, "server": {"state_rate_hz": 20, "open_viewing": open_viewing},
                           "record": {"foxglove_port": 0}},  # every websocket there is, Foxglove's included
                          REPO / "configs")
    return ThreadedServer(Runtime(config), AuthPolicy(TOKEN, loopback=True))


@pytest.fixture(scope="module")
def guarded():
    s = serve(open_viewing=False)
    yield s
    s.close()


@pytest.fixture(scope="module")
def viewing():
    s = serve(open_viewing=True)
    yield s
    s.close()


def http_routes(server: ThreadedServer) -> list[tuple[str, str]]:
    """(method, concrete path) of every HTTP route and the static mount; path parameters filled in."""
    found = set()
    for path, route in app_routes(_app(server).routes):
        if isinstance(route, Route):
            for method in route.methods or ():
                found.add((method, re.sub(r"\{[^}]+\}", "x", path.replace("{robot}", "burger"))))
        elif isinstance(route, Mount):
            found.add(("GET", path + "/console.js"))
    assert {("GET", "/"), ("GET", "/api/v1/state"), ("POST", "/api/v1/drive"), ("GET", "/viewer/"),
            ("GET", "/static/console.js")} <= found, sorted(found)
    return sorted(found)


def websocket_paths(server: ThreadedServer) -> list[str]:
    paths = sorted(path for path, route in app_routes(_app(server).routes) if isinstance(route, WebSocketRoute))
    assert {"/api/v1/teleop", "/api/v1/live/points", "/viewer/ws"} <= set(paths), paths
    return paths


def _app(server: ThreadedServer):
    return server.server.config.app  # the FastAPI app uvicorn serves


def request(server: ThreadedServer, method: str, path: str, **kwargs):
    return server.http.request(method, path, content=b"{}" if method not in ("GET", "HEAD") else None,
                               follow_redirects=False, **kwargs)


async def _handshake(url: str, **kwargs) -> int:
    try:
        async with websockets.connect(url, open_timeout=10, max_size=None, **kwargs):
            return 101
    except websockets.InvalidStatus as exc:
        return exc.response.status_code


def handshake(server: ThreadedServer, path: str, **kwargs) -> int:
    url = server.url.replace("http", "ws") + path
    return asyncio.run(_handshake(url, subprotocols=SUBPROTOCOLS.get(path), **kwargs))


def test_without_the_token_every_route_is_refused_but_stopping(guarded) -> None:
    answers = {(m, p): request(guarded, m, p).status_code for m, p in http_routes(guarded)}
    assert {k: c for k, c in answers.items() if k in OPEN} == {k: 200 for k in OPEN}
    assert {k: c for k, c in answers.items() if k not in OPEN and c != 401} == {}
    assert guarded.runtime.arbiter.state().estop  # the open e-stop latched; reset it with the token
    assert guarded.http.post("/api/v1/estop/reset", headers=BEARER).status_code == 200


def test_with_the_token_the_routes_answer(guarded) -> None:
    for path in ("/", "/xr/", "/docs", "/viewer/", "/api/v1/state", "/static/console.js", "/openapi.json"):
        assert guarded.http.get(path, headers=BEARER).status_code == 200, path
    with httpx.Client(base_url=guarded.url) as browser:  # a cookie jar of its own
        assert browser.get("/?xtoken=" + TOKEN, follow_redirects=False).status_code == 401
        assert browser.get("/?token=guess", follow_redirects=False).status_code == 303  # the login link is open...
        assert browser.get("/").status_code == 401  # ...and sets no cookie for a wrong token
        assert browser.get("/?token=" + TOKEN, follow_redirects=False).status_code == 303
        assert browser.get("/").status_code == 200 and browser.get("/api/v1/state").status_code == 200


def test_without_the_token_no_websocket_opens_but_the_teleop_one_which_only_stops(guarded) -> None:
    for path in websocket_paths(guarded):
        if path not in TELEOP_SOCKETS:
            assert handshake(guarded, path) == 401, path
            assert handshake(guarded, path, additional_headers=BEARER) == 101, path
    assert handshake(guarded, "/api/v1/live/points?token=" + TOKEN) == 101

    async def tokenless_teleop() -> list[dict]:
        async with websockets.connect(guarded.ws_url) as ws:
            await ws.send(json.dumps({"type": "acquire", "holder": "intruder"}))
            await ws.send(json.dumps({"type": "ping", "seq": 1, "client_time_ms": 0}))
            await ws.send(json.dumps({"type": "estop"}))
            got = []
            try:
                while True:
                    got.append(json.loads(await asyncio.wait_for(ws.recv(), 1.5)))
            except TimeoutError:
                return got

    got = asyncio.run(tokenless_teleop())
    assert [m["type"] for m in got] == ["error", "error"]  # no telemetry, no lease, no pong
    assert guarded.runtime.arbiter.lease_holder is None
    assert guarded.runtime.arbiter.state().estop  # ...but its e-stop latched
    assert guarded.http.post("/api/v1/estop/reset", headers=BEARER).status_code == 200


def test_open_viewing_lets_read_only_routes_through_and_nothing_that_changes_state(viewing) -> None:
    answers = {(m, p): request(viewing, m, p).status_code for m, p in http_routes(viewing)}
    reads = {k: c for k, c in answers.items() if k[0] in ("GET", "HEAD") and c == 401}
    writes = {k: c for k, c in answers.items() if k[0] not in ("GET", "HEAD") and k not in OPEN and c != 401}
    assert reads == {} and writes == {}
    for path in websocket_paths(viewing):
        assert handshake(viewing, path) == 101, path

    async def watch_then_try_to_drive() -> tuple[bool, dict]:
        async with websockets.connect(viewing.ws_url) as ws:
            first = json.loads(await asyncio.wait_for(ws.recv(), 5))
            await ws.send(json.dumps({"type": "acquire", "holder": "watcher"}))
            while (m := json.loads(await asyncio.wait_for(ws.recv(), 5)))["type"] != "lease":
                pass
            return first["type"] == "state", m

    telemetry, lease = asyncio.run(watch_then_try_to_drive())
    assert telemetry and lease["ok"] is False and "token" in lease["error"]
    wait_for(lambda: viewing.runtime.arbiter.lease_holder is None, 1, "no lease")
