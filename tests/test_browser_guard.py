"""The browser guard's REST refusals, in process (quick enough to run per mutant; the same attacks
against a real uvicorn server are tests/test_server_security.py's): each refusal is a JSON
`{"detail": ...}` with its status, and nothing reaches the route."""

from __future__ import annotations

import pathlib
import socket

import pytest
from fastapi import FastAPI
from starlette.testclient import TestClient, WebSocketDenialResponse

from rf.config import parse_config
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.security import BrowserGuard, BrowserGuardMiddleware, _is_json
from support import RecordingLink, refused_without_denial_extension

REPO = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def rig():
    link = RecordingLink()
    link.start()
    config = parse_config({"link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
                           "scene": {"enabled": False}}, REPO / "configs")
    runtime = Runtime(config, link=link, with_viewer=False)
    with TestClient(create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False),
                    base_url="http://127.0.0.1") as client:
        yield client, runtime
    runtime.arbiter.close()


def refused(r, status: int, words: str) -> None:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"] == "application/json"
    assert int(r.headers["content-length"]) == len(r.content)
    assert words in r.json()["detail"], r.json()


def test_rest_refusals_are_json_and_change_nothing(rig) -> None:
    client, runtime = rig
    body = '{"holder": "evil"}'
    json_type = {"Content-Type": "application/json"}
    refused(client.post("/api/v1/lease/acquire", content=body, headers={**json_type, "Host": "rebound.evil.example"}),
            400, "add it to server.allowed_hosts if you reach the server by that name")
    refused(client.post("/api/v1/lease/acquire", content=body, headers={**json_type, "Origin": "http://evil.example"}),
            403, "may not control this server (same origin or server.allowed_origins only)")
    for headers in ({"Content-Type": "text/plain"}, {}):  # a body without a type too
        r = client.post("/api/v1/lease/acquire", content=body, headers=headers)
        refused(r, 415, "application/json")
        assert r.json()["detail"] == "state-changing requests take a JSON body: send Content-Type: application/json"
    assert runtime.arbiter.lease_holder is None
    assert client.post("/api/v1/lease/acquire", content=body, headers=json_type).status_code == 200  # the console's own
    # ... and under TLS its https origin (the scheme the request came in by, not http)
    r = client.post("https://127.0.0.1/api/v1/lease/release", content='{"lease_id": "x"}',
                    headers={**json_type, "Origin": "https://127.0.0.1"})
    assert (r.status_code, r.json()["detail"]) == (409, "this lease id does not hold the drive lease")  # the route's
    refused(client.post("https://127.0.0.1/api/v1/lease/release", content='{"lease_id": "x"}',
                        headers={**json_type, "Origin": "http://127.0.0.1"}), 403, "may not control this server")
    r = client.post("/api/v1/estop", content="x", headers={"Content-Type": "text/plain", "Origin": "http://evil.example"})
    assert r.status_code == 200 and runtime.arbiter.state().estop  # stopping is never refused


# ---------------------------------------------------------------- the guard's parts, one at a time
def test_names_the_server_answers_to() -> None:
    named = BrowserGuard.from_config("Robot-Host.Example")  # bound to a name: that name, lower-cased
    assert named.host_allowed("robot-host.example:8000") and named.host_allowed("ROBOT-HOST.example")
    hostname = socket.gethostname()  # this machine's own names, whatever it is bound to
    for guard in (named, BrowserGuard.from_config("0.0.0.0")):
        assert guard.host_allowed(f"{hostname}:8000") and guard.host_allowed(f"{hostname.upper()}.local")
    assert not BrowserGuard.from_config("0.0.0.0").host_allowed("robot-host.example")
    with pytest.raises(ValueError, match=r"server.allowed_origins: 'ops.example.org' is not an http\(s\) origin"):
        BrowserGuard.from_config("127.0.0.1", allowed_origins=["ops.example.org"])


def test_origins_the_server_takes() -> None:
    guard = BrowserGuard.from_config("127.0.0.1")
    assert guard.origin_allowed("https://10.1.2.3:8443", "wss", "10.1.2.3:8443")  # a wss handshake: its https page
    assert guard.origin_allowed("https://localhost", "wss", "localhost")
    assert not guard.origin_allowed("http://10.1.2.3:8443", "wss", "10.1.2.3:8443")
    assert not guard.origin_allowed("https://10.1.2.3:8443", "ws", "10.1.2.3:8443")
    for origin in ("http://", "http://:8000", "ftp://localhost", "http://localhost:99999"):  # no host, not http(s)
        assert not guard.origin_allowed(origin, "http", "localhost:8000"), origin
    assert not guard.origin_allowed("http://localhost", "http", "localhost:notaport")  # a Host that does not parse


@pytest.mark.parametrize("content_type, json_body", [
    ("application/json", True), ("Application/JSON; charset=utf-8", True), ("application/json;charset=utf-8; x=1", True),
    ("application/merge-patch+json", True), ("application/problem+json; charset=utf-8", True),
    ("text/plain", False), ("application/x-www-form-urlencoded", False), ("multipart/form-data; boundary=x", False),
    ("text/plain; x=application/json", False), ("text/x+json", False), ("application/jsonp", False), ("", False),
])
def test_which_bodies_count_as_json(content_type: str, json_body: bool) -> None:
    assert _is_json(content_type) is json_body


def test_form_bodies_are_refused_before_the_route(rig) -> None:
    client, runtime = rig
    before = runtime.arbiter.lease_holder
    for content_type in ("application/x-www-form-urlencoded", "multipart/form-data; boundary=x"):
        refused(client.post("/api/v1/lease/acquire", content="holder=evil", headers={"Content-Type": content_type}),
                415, "application/json")
    assert runtime.arbiter.lease_holder == before


def test_a_refused_websocket_handshake_is_a_json_denial(rig) -> None:
    client, _ = rig
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("ws://127.0.0.1/api/v1/teleop", headers={"Origin": "http://evil.example"}):
            pass
    refused(denied.value, 403, "may not control this server")


def test_a_fleet_robots_stop_and_estop_pass_from_any_origin_and_its_other_routes_do_not() -> None:
    """Stopping is never refused (a page of any origin may stop a robot); under a fleet robot's
    prefix too, and only its stop and e-stop."""
    app = FastAPI()
    for path in ("/api/v1/robots/b1/stop", "/api/v1/robots/b1/estop", "/api/v1/robots/b1/drive", "/api/v1/robots/stop"):
        app.add_api_route(path, lambda: {"ok": True}, methods=["POST"], name=path)
    app.add_middleware(BrowserGuardMiddleware, guard=BrowserGuard.from_config("127.0.0.1"))
    foreign = {"Origin": "http://evil.example", "Content-Type": "text/plain"}
    with TestClient(app, base_url="http://127.0.0.1") as client:
        assert client.post("/api/v1/robots/b1/stop", content="x", headers=foreign).json() == {"ok": True}
        assert client.post("/api/v1/robots/b1/estop", content="x", headers=foreign).json() == {"ok": True}
        refused(client.post("/api/v1/robots/b1/drive", content="{}", headers={**foreign, "Content-Type": "application/json"}),
                403, "may not control this server")
        refused(client.post("/api/v1/robots/stop", content="{}", headers={**foreign, "Content-Type": "application/json"}),
                403, "may not control this server")


def test_without_the_denial_extension_a_refused_websocket_is_closed_with_1008_and_the_reason() -> None:
    """A server without the websocket denial response extension (uvicorn has it; others may not)
    raises on its messages: the handshake is then refused with a close, policy violation."""
    sent = refused_without_denial_extension(
        lambda app: BrowserGuardMiddleware(app, BrowserGuard.from_config("127.0.0.1")),
        {"type": "websocket", "path": "/api/v1/teleop", "headers": [(b"host", b"rebound.evil.example")]})
    assert len(sent) == 1 and sent[0]["type"] == "websocket.close" and sent[0]["code"] == 1008, sent
    reason = sent[0]["reason"]
    assert reason.startswith("Host 'rebound.evil.example' is not a name") and len(reason) == 120  # a close frame holds 123 bytes
