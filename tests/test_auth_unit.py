"""server.auth's parts one at a time, in process: where the token is read from, the routes'
`require_token` dependency without the token gate in front of it, and the token gate without the
routes' dependency behind it.

In the app the two layers back each other up (a route refused by the gate is never asked, and a
route's own 401 answers whatever the gate lets through), so a bug in either one alone would not
show through the app's routes: tests/test_token_rules.py and tests/test_token_mode.py try the app;
this file tries each layer on a bare app of its own.
"""

from __future__ import annotations

import pytest
from fastapi import Depends, FastAPI, WebSocket
from starlette.testclient import TestClient, WebSocketDenialResponse

from server.auth import COOKIE, AuthPolicy, TokenGateMiddleware, presented_token, require_token, websocket_authorised
from server.security import single_robot_path
from support import refused_without_denial_extension

TOKEN = "s3cret=="  # base64-like: its padding holds '=' (a cookie value may)


def scope(kind: str = "http", headers: dict[str, str] | None = None, query: bytes | None = None) -> dict:
    s = {"type": kind, "headers": [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]}
    if query is not None:
        s["query_string"] = query
    return s


def test_listening_beyond_loopback_without_a_token_is_refused_saying_how_to_set_one() -> None:
    with pytest.raises(ValueError, match=r"^refusing to listen beyond loopback without a token: set server.token or RF_TOKEN$"):
        AuthPolicy(None, loopback=False)
    assert not AuthPolicy(None, loopback=True).required and AuthPolicy("t", loopback=False).required
    assert "pass-w0rd" not in repr(AuthPolicy("pass-w0rd", loopback=True))  # logs never show it


@pytest.mark.parametrize("headers, query, kind, expected", [
    ({"Authorization": f"Bearer {TOKEN}"}, None, "http", TOKEN),
    ({"Authorization": f"bearer  {TOKEN} "}, None, "http", TOKEN),  # scheme any case, spaces trimmed
    ({"Authorization": f"Basic {TOKEN}"}, None, "http", None),  # not a bearer token
    ({"Authorization": "Bearer "}, None, "http", None),
    ({"Cookie": f"theme=dark; {COOKIE}=s3cret%3D%3D; other=1"}, None, "http", TOKEN),  # percent-decoded
    ({"Cookie": f"{COOKIE}={TOKEN}"}, None, "http", TOKEN),  # '=' inside the value is the value's
    ({"Cookie": "theme=dark; other=1"}, None, "http", None),  # other cookies are not the token
    ({"Cookie": f"x{COOKIE}={TOKEN}"}, None, "http", None),
    ({"Cookie": f"{COOKIE}="}, None, "http", None),
    ({}, b"token=abc&token=def", "websocket", "abc"),  # ?token= on a websocket: the first one
    ({}, b"token=abc", "http", None),  # ... but never on a REST request (it would be logged as a URL)
    ({}, b"other=1", "websocket", None),
    ({}, None, "websocket", None),
    ({"Authorization": "Bearer from-header", "Cookie": f"{COOKIE}=from-cookie"}, b"token=from-query", "websocket",
     "from-header"),  # the header first, then the cookie, then the query
    ({"Cookie": f"{COOKIE}=from-cookie"}, b"token=from-query", "websocket", "from-cookie"),
])
def test_presented_token(headers, query, kind, expected) -> None:
    assert presented_token(scope(kind, headers, query)) == expected


def dependency_app() -> FastAPI:
    """`require_token` and `websocket_authorised` on their own: no token gate in front."""
    app = FastAPI()
    app.state.auth = AuthPolicy(TOKEN, loopback=False)

    @app.post("/guarded", dependencies=[Depends(require_token)])
    def guarded() -> dict:
        return {"ok": True}

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        await websocket.send_json({"authorised": websocket_authorised(websocket)})
        await websocket.close()

    return app


def test_require_token_refuses_without_the_token_and_takes_bearer_or_cookie() -> None:
    with TestClient(dependency_app()) as client:
        for headers in ({}, {"Authorization": "Bearer guess"}, {"Cookie": f"{COOKIE}=guess"}):
            r = client.post("/guarded", headers=headers)
            assert r.status_code == 401, (headers, r.status_code)
            assert r.headers["www-authenticate"] == "Bearer"
            assert r.json()["detail"] == "a valid token is required for this action (Authorization: Bearer <token>)"
        assert client.post("/guarded", headers={"Authorization": f"Bearer {TOKEN}"}).json() == {"ok": True}
        client.cookies.set(COOKIE, TOKEN)
        assert client.post("/guarded").json() == {"ok": True}


def test_websocket_authorised_reads_the_query_token_and_the_cookie() -> None:
    with TestClient(dependency_app()) as client:
        for url, authorised in (("/ws", False), ("/ws?token=guess", False), (f"/ws?token={TOKEN}", True)):
            with client.websocket_connect(url) as ws:
                assert ws.receive_json() == {"authorised": authorised}, url
        client.cookies.set(COOKIE, TOKEN)
        with client.websocket_connect("/ws") as ws:
            assert ws.receive_json() == {"authorised": True}


def gated_app(open_viewing: bool) -> FastAPI:
    """The token gate on its own: routes without any dependency behind it."""
    app = FastAPI()

    @app.get("/")
    def login() -> dict:
        return {"page": "console"}

    @app.get("/api/v1/state")
    def state() -> dict:
        return {"state": 1}

    @app.head("/api/v1/state")
    def state_head() -> None:
        return None

    for method, path in (("POST", "/api/v1/stop"), ("POST", "/api/v1/estop"), ("POST", "/api/v1/drive"),
                         ("PUT", "/api/v1/teleop/caps"), ("GET", "/api/v1/stop"),
                         ("POST", "/api/v1/robots/b1/stop"), ("POST", "/api/v1/robots/b1/estop"),
                         ("POST", "/api/v1/robots/b1/drive"), ("POST", "/api/v1/robots/stop")):
        app.add_api_route(path, lambda: {"ok": True}, methods=[method], name=f"{method} {path}")

    for path in ("/api/v1/teleop", "/api/v1/live/points", "/api/v1/robots/b1/teleop", "/api/v1/robots/b1/live/points"):
        @app.websocket(path)
        async def ws(websocket: WebSocket) -> None:
            await websocket.accept()
            await websocket.send_json({"open": True})
            await websocket.close()

    app.add_middleware(TokenGateMiddleware, policy=AuthPolicy(TOKEN, loopback=False), open_viewing=open_viewing)
    return app


def gate_refused(r, head: bool = False) -> None:
    assert r.status_code == 401, r.status_code
    assert r.headers["www-authenticate"] == "Bearer" and r.headers["content-type"] == "application/json"
    if head:  # no body
        return
    assert int(r.headers["content-length"]) == len(r.content)
    assert r.json()["detail"] == ("a valid token is required (Authorization: Bearer <token>, or open the link "
                                  "`rf serve` printed, /?token=…)")  # both ways to present it


def test_the_gate_refuses_everything_without_the_token_but_stopping_and_the_login_link() -> None:
    with TestClient(gated_app(open_viewing=False)) as client:
        gate_refused(client.get("/api/v1/state"))  # watching needs it too
        gate_refused(client.head("/api/v1/state"), head=True)
        gate_refused(client.get("/"))
        gate_refused(client.get("/?other=1"))
        gate_refused(client.post("/?token=x"))  # the login link is a GET
        gate_refused(client.post("/api/v1/drive"))
        gate_refused(client.put("/api/v1/teleop/caps"))
        gate_refused(client.get("/api/v1/stop"))  # stopping is a POST
        assert client.post("/api/v1/stop").json() == {"ok": True}
        assert client.post("/api/v1/estop").json() == {"ok": True}
        assert client.get("/?token=anything").json() == {"page": "console"}  # the route checks it, then redirects
        with pytest.raises(WebSocketDenialResponse) as refused:
            with client.websocket_connect("/api/v1/live/points"):
                pass
        gate_refused(refused.value)
        with client.websocket_connect("/api/v1/teleop") as ws:  # opens; the route serves it stop and e-stop only
            assert ws.receive_json() == {"open": True}
        for headers in ({"Authorization": f"Bearer {TOKEN}"}, {"Cookie": f"{COOKIE}={TOKEN}"}):
            assert client.put("/api/v1/teleop/caps", headers=headers).json() == {"ok": True}
            assert client.get("/api/v1/state", headers=headers).json() == {"state": 1}
        with client.websocket_connect(f"/api/v1/live/points?token={TOKEN}") as ws:
            assert ws.receive_json() == {"open": True}


@pytest.mark.parametrize("path, rule_path", [
    ("/api/v1/robots/b1/stop", "/api/v1/stop"),
    ("/api/v1/robots/b1/estop/reset", "/api/v1/estop/reset"),  # the rest whole, not its last part
    ("/api/v1/robots/b1/", "/api/v1/robots/b1/"),  # no route under the robot: as it is
    ("/api/v1/robots/b1", "/api/v1/robots/b1"),
    ("/api/v1/robots//stop", "/api/v1/robots//stop"),  # no name: as it is
    ("/api/v1/robots", "/api/v1/robots"),
    ("/api/v1/stop", "/api/v1/stop"),
    ("/viewer/robots/b1/stop", "/viewer/robots/b1/stop"),  # only under the API's robots prefix
])
def test_a_fleet_robots_path_is_named_as_its_default_robot_twin_for_the_rules(path: str, rule_path: str) -> None:
    assert single_robot_path(path) == rule_path


def test_the_gate_opens_a_fleet_robots_stop_and_teleop_socket_as_the_default_robots_and_nothing_else() -> None:
    with TestClient(gated_app(open_viewing=False)) as client:
        assert client.post("/api/v1/robots/b1/stop").json() == {"ok": True}
        assert client.post("/api/v1/robots/b1/estop").json() == {"ok": True}
        gate_refused(client.post("/api/v1/robots/b1/drive"))
        gate_refused(client.post("/api/v1/robots/stop"))  # no robot named: not the stop route
        with client.websocket_connect("/api/v1/robots/b1/teleop") as ws:
            assert ws.receive_json() == {"open": True}
        with pytest.raises(WebSocketDenialResponse) as refused:
            with client.websocket_connect("/api/v1/robots/b1/live/points"):
                pass
        gate_refused(refused.value)


def test_open_viewing_lets_reads_and_sockets_through_without_the_token_and_nothing_else() -> None:
    with TestClient(gated_app(open_viewing=True)) as client:
        assert client.get("/api/v1/state").json() == {"state": 1}
        assert client.head("/api/v1/state").status_code == 200
        with client.websocket_connect("/api/v1/live/points") as ws:
            assert ws.receive_json() == {"open": True}
        gate_refused(client.post("/api/v1/drive"))
        gate_refused(client.put("/api/v1/teleop/caps"))


def test_without_the_denial_extension_the_gate_closes_a_tokenless_websocket_with_1008() -> None:
    """A server without the websocket denial response extension raises on its messages: the gate
    then refuses the handshake with a close, policy violation, saying why."""
    sent = refused_without_denial_extension(
        lambda app: TokenGateMiddleware(app, AuthPolicy(TOKEN, loopback=False), open_viewing=False),
        {"type": "websocket", "path": "/api/v1/live/points", "headers": []})
    assert sent == [{"type": "websocket.close", "code": 1008, "reason": "a valid token is required"}]
