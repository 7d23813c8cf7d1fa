"""The browser-facing guards and bounds, tried as an attacker would, against a real uvicorn server.

Each test names what an attacking page (or client) does and checks that it gets nothing and
changes nothing: another origin's websocket or POST, a DNS-rebound Host name, a CORS "simple"
body-less text/plain request, a foreign-origin 3D-view connection, a NaN from the viser panel,
renders as a CPU sink, a console that stops reading, a non-ASCII lease id, forged log lines.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import math
import socket
import time

import httpx
import msgspec
import pytest
import viser
import websockets

from rf.config import parse_config
from rf.logs import SafeFormatter, escape_control
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.security import BrowserGuard
from server.threaded import ThreadedServer
from support import wait_for
from test_server_api import REPO, SIM_CONFIG

EVIL = "http://evil.example"
VISER_SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def served():
    """The simulator with the 3D view (viser behind /viewer/ws) and a small live camera."""
    config = parse_config({
        **SIM_CONFIG,
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"width": 96, "height": 54, "rate_hz": 15.0}},
        "server": {"state_rate_hz": 20, "allowed_origins": ["https://ops.example.org"],
                   "render_max_pixels": 64 * 64, "render_max_concurrent": 1},
    }, REPO / "configs")
    s = ThreadedServer(Runtime(config), AuthPolicy(None, loopback=True))
    yield s
    s.close()


@pytest.fixture(scope="module")
def guarded():
    """A server with a token configured (as on a shared machine or beyond loopback)."""
    config = parse_config({**SIM_CONFIG, "server": {"state_rate_hz": 20}}, REPO / "configs")
    s = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy("s3cret-token", loopback=True))
    yield s
    s.close()


def own_origin(served) -> str:
    return served.url  # http://127.0.0.1:PORT


def lease_holder(served) -> str | None:
    return served.http.get("/api/v1/state").json()["lease_holder"]


async def _handshake(url: str, origin: str | None = None, host: str | None = None, subprotocols=None) -> int:
    """The HTTP status of a websocket handshake (101 when it opened)."""
    headers = {}
    if host is not None:
        headers["Host"] = host
    try:
        async with websockets.connect(url, origin=origin, additional_headers=headers, subprotocols=subprotocols,
                                      open_timeout=10):
            return 101
    except websockets.InvalidStatus as exc:
        return exc.response.status_code


def handshake(*args, **kwargs) -> int:
    return asyncio.run(_handshake(*args, **kwargs))


# ---------------------------------------------------------------- Origin and Host
def test_cross_origin_teleop_websocket_is_refused(served) -> None:
    assert handshake(served.ws_url, origin=EVIL) == 403
    assert handshake(served.ws_url, origin="null") == 403  # sandboxed frames, file:// pages
    assert handshake(served.ws_url, origin=own_origin(served)) == 101
    assert handshake(served.ws_url, origin="https://ops.example.org") == 101  # server.allowed_origins
    assert handshake(served.ws_url) == 101  # a non-browser client sends no Origin


def test_a_foreign_page_cannot_take_the_lease_or_drive_through_the_websocket(served) -> None:
    """The whole attack, not only the handshake: nothing reaches the arbiter."""
    taken: list = []
    unsubscribe = served.runtime.arbiter.targets.subscribe(taken.append)

    async def attack() -> None:
        async with websockets.connect(served.ws_url, origin=EVIL) as ws:
            await ws.send(json.dumps({"type": "acquire", "holder": "evil"}))

    try:
        with pytest.raises(websockets.InvalidStatus):
            asyncio.run(attack())
    finally:
        unsubscribe()
    assert taken == [] and lease_holder(served) is None


def test_rebound_host_names_are_refused(served) -> None:
    port = served.url.rsplit(":", 1)[1]
    evil_host = f"rebound.evil.example:{port}"
    r = served.http.get("/api/v1/state", headers={"Host": evil_host})
    assert r.status_code == 400 and "allowed_hosts" in r.json()["detail"]
    r = served.http.post("/api/v1/lease/acquire", json={"holder": "rebound"},
                         headers={"Host": evil_host, "Origin": f"http://{evil_host}"})
    assert r.status_code == 400 and lease_holder(served) is None
    assert handshake(served.ws_url, host=evil_host, origin=f"http://{evil_host}") == 400
    assert served.http.get("/", headers={"Host": evil_host}).status_code == 400
    for name in (f"localhost:{port}", f"127.0.0.1:{port}", f"[::1]:{port}", f"{socket.gethostname()}:{port}"):
        assert served.http.get("/api/v1/state", headers={"Host": name}).status_code == 200, name


def test_cross_origin_rest_calls_are_refused_and_change_nothing(served) -> None:
    r = served.http.post("/api/v1/lease/acquire", json={"holder": "evil"}, headers={"Origin": EVIL})
    assert r.status_code == 403 and "Origin" in r.json()["detail"]
    assert lease_holder(served) is None
    served.http.post("/api/v1/estop", json={"reason": "pytest"})
    r = served.http.post("/api/v1/estop/reset", headers={"Origin": EVIL})
    assert r.status_code == 403
    assert served.http.get("/api/v1/state").json()["estop"] is True  # still latched
    assert served.http.post("/api/v1/estop/reset", headers={"Origin": own_origin(served)}).status_code == 200
    assert served.http.get("/api/v1/state").json()["estop"] is False


def test_bodyless_text_plain_acquire_is_refused(served) -> None:
    """A CORS simple request (no preflight): what any page can send with fetch(..., {mode: 'no-cors'})."""
    with httpx.Client(base_url=served.url) as raw:  # no default JSON content type
        for headers, body in (({"Content-Type": "text/plain"}, b""),
                              ({"Content-Type": "text/plain;charset=UTF-8"}, b'{"holder": "evil"}'),
                              ({"Content-Type": "application/x-www-form-urlencoded"}, b"holder=evil"),
                              ({}, b'{"holder": "evil"}')):
            r = raw.post("/api/v1/lease/acquire", headers=headers, content=body)
            assert r.status_code == 415 and "application/json" in r.json()["detail"], (headers, r.text)
        assert lease_holder(served) is None
        # The same call as JSON from a script works (no Origin: judged by the token rules).
        r = raw.post("/api/v1/lease/acquire", json={"holder": "script"})
        assert r.status_code == 200
        assert raw.post("/api/v1/lease/release", json={"lease_id": r.json()["lease_id"]}).status_code == 200


def test_stopping_is_never_refused_whatever_the_origin_or_body(served) -> None:
    with httpx.Client(base_url=served.url) as raw:
        assert raw.post("/api/v1/stop", headers={"Origin": EVIL, "Content-Type": "text/plain"}).status_code == 200
        assert raw.post("/api/v1/estop", headers={"Origin": EVIL}, content=b"x").status_code == 200
    assert served.http.get("/api/v1/state").json()["estop"] is True
    assert served.http.post("/api/v1/estop/reset").status_code == 200


def test_browser_guard_unit() -> None:
    guard = BrowserGuard.from_config("0.0.0.0", ["robot.lab.example", "*.ops.example"], ["https://ops.example.org:8443"])
    for host in ("localhost:8000", "LOCALHOST", "app.localhost:1", "10.1.2.3:8000", "[fe80::1]:80", "robot.lab.example",
                 "x.ops.example:8000"):
        assert guard.host_allowed(host), host
    for host in (None, "", "evil.example", "robot.lab.example.evil.example", "ops.example", "localhost:notaport"):
        assert not guard.host_allowed(host), host
    assert guard.origin_allowed("http://10.1.2.3:8000", "http", "10.1.2.3:8000")
    assert guard.origin_allowed("http://localhost", "ws", "localhost:80")  # default port either way
    assert guard.origin_allowed("https://ops.example.org:8443", "http", "localhost:8000")
    assert not guard.origin_allowed("https://10.1.2.3:8000", "http", "10.1.2.3:8000")  # other scheme
    assert not guard.origin_allowed("http://10.1.2.3:8001", "http", "10.1.2.3:8000")  # other port
    assert not guard.origin_allowed("null", "http", "localhost:8000")
    with pytest.raises(ValueError):
        BrowserGuard.from_config("127.0.0.1", allowed_origins=["ops.example.org"])


# ---------------------------------------------------------------- the 3D view
def test_viser_listens_on_loopback_only(served) -> None:
    viewer = served.runtime.viewer
    assert viewer._host == "127.0.0.1"
    with socket.socket() as s:
        s.settimeout(2)
        s.connect(("127.0.0.1", viewer.port))  # reachable from this machine (the proxy's upstream)


def test_foreign_origin_gets_no_3d_view_and_own_origin_gets_the_scene(served) -> None:
    url = served.url.replace("http", "ws") + "/viewer/ws"
    assert handshake(url, origin=EVIL, subprotocols=[VISER_SUBPROTOCOL]) == 403

    async def first_message() -> bytes:
        async with websockets.connect(url, origin=own_origin(served), subprotocols=[VISER_SUBPROTOCOL],
                                      max_size=None) as ws:
            assert ws.subprotocol == VISER_SUBPROTOCOL
            return await asyncio.wait_for(ws.recv(), 10)

    message = asyncio.run(first_message())
    assert isinstance(message, bytes) and len(message) > 16  # viser's framed scene/GUI messages


CAMERA_MESSAGE = msgspec.msgpack.encode({
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 1.0],
    "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
    "look_at": [1.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})


async def _messages_within(url: str, seconds: float, **connect) -> list:
    """Every message a viser client gets in `seconds` after it connects and reports its camera (as
    a browser does); the handshake's own refusal counts as none."""
    got: list = []
    try:
        async with websockets.connect(url, subprotocols=[VISER_SUBPROTOCOL], max_size=None, open_timeout=5,
                                      **connect) as ws:
            await ws.send(CAMERA_MESSAGE)
            deadline = time.monotonic() + seconds
            while (left := deadline - time.monotonic()) > 0:
                got.append(await asyncio.wait_for(ws.recv(), left))
    except (TimeoutError, websockets.ConnectionClosed, websockets.InvalidStatus, OSError):
        pass
    return got


@pytest.mark.parametrize("origin", [EVIL, None, "http://127.0.0.1"])
def test_a_direct_websocket_to_viser_gets_no_message_whatever_its_origin(served, origin) -> None:
    """A page (or any local client) that found viser's port goes around /viewer/ws: nothing."""
    viewer = served.runtime.viewer
    url = f"ws://127.0.0.1:{viewer.port}"
    before = set(viewer.clients())
    assert asyncio.run(_messages_within(url, 3.0, origin=origin)) == []
    assert set(viewer.clients()) - before == set()  # never a view: no scene, clouds or twin for it
    # The relay's own sockets still get the view, and a closed one's port is not the relay's any more.
    assert asyncio.run(_messages_within(served.url.replace("http", "ws") + "/viewer/ws", 1.0,
                                        origin=own_origin(served)))
    wait_for(lambda: not viewer.relay_gate._relay_ports, 10, "the relay's closed socket to be forgotten")


class RecordedTunnel:
    """Stands in for viser's share tunnel (`viser._tunnel.ViserTunnel`): records, never connects."""

    opened: list = []

    def __init__(self, *args, **kwargs) -> None:
        RecordedTunnel.opened.append(args)

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_share_url_requests_are_dropped_and_open_no_tunnel(served, monkeypatch) -> None:
    import viser._viser

    monkeypatch.setattr(viser._viser, "ViserTunnel", RecordedTunnel)
    RecordedTunnel.opened = []
    url = served.url.replace("http", "ws") + "/viewer/ws"

    async def ask_for_a_tunnel() -> None:
        async with websockets.connect(url, origin=own_origin(served), subprotocols=[VISER_SUBPROTOCOL],
                                      max_size=None) as ws:
            await ws.send(CAMERA_MESSAGE)
            for message in ("ShareUrlRequest", "ShareUrlDisconnect", "ShareUrlRequest"):
                await ws.send(msgspec.msgpack.encode({"type": message}))
            await asyncio.sleep(2.0)  # viser's handler would run on its thread pool meanwhile

    # viser itself has no share handler left, should a message ever reach it...
    websock = served.runtime.viewer.server._websock_server
    share = (viser._messages.ShareUrlRequest, viser._messages.ShareUrlDisconnect)
    assert not set(share) & set(websock._incoming_handlers)
    # ...and none does: a handler put back for the test hears nothing through the relay.
    reached: list = []
    for message_cls in share:
        websock.register_handler(message_cls, lambda client_id, message: reached.append(message))
    try:
        asyncio.run(ask_for_a_tunnel())
    finally:
        for message_cls in share:
            websock.unregister_handler(message_cls)
    assert reached == [] and RecordedTunnel.opened == []


def test_the_relay_forwards_only_what_a_view_sends() -> None:
    from server.viewer.relay_gate import FORWARDED, message_type

    assert message_type(CAMERA_MESSAGE) == "ViewerCameraMessage" and "ViewerCameraMessage" in FORWARDED
    for kind in ("ShareUrlRequest", "ShareUrlDisconnect", "FileTransferStartUpload", "ScenePointerMessage"):
        assert message_type(msgspec.msgpack.encode({"type": kind})) not in FORWARDED
    assert message_type("text") is None and message_type(b"\xc1") is None and message_type(msgspec.msgpack.encode([1])) is None


def test_viser_panel_values_are_validated_like_rest(served) -> None:
    """A client sends its camera dropdown a value outside its options, as viser's own
    GuiUpdateMessage: refused, the view keeps its mode (viser holds no GUI value to its options)."""
    viewer = served.runtime.viewer
    url = served.url.replace("http", "ws") + "/viewer/ws"

    async def send_updates() -> tuple[int, str]:
        before = set(viewer.clients())
        async with websockets.connect(url, origin=own_origin(served), subprotocols=[VISER_SUBPROTOCOL],
                                      max_size=None) as ws:
            # viser counts a client as connected once it reports its camera, as the browser does.
            await ws.send(msgspec.msgpack.encode({
                "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 1.0],
                "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
                "look_at": [1.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]}))
            new = await asyncio.to_thread(wait_for, lambda: set(viewer.clients()) - before, 10, "the view to connect")
            client_id = next(iter(new))
            view = viewer.clients()[client_id]
            # The view is listed a moment before its connect handler has added the dropdown.
            await asyncio.to_thread(wait_for, lambda: view.mode_dropdown is not None, 10, "the camera dropdown")
            uuid = view.mode_dropdown._impl.uuid
            for value in ("warp", math.nan, None, 5):
                await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}))
            await asyncio.sleep(1.0)
            return client_id, viewer.clients()[client_id].mode

    _, mode = asyncio.run(send_updates())
    assert mode == "free"
    with pytest.raises(ValueError):
        viewer.set_point_size(math.nan)  # the point size check lives in the viewer, below every front end
    with pytest.raises(ValueError):
        viewer.set_camera_mode(next(iter(viewer.clients()), 0), "warp")


def test_parallel_view_changes_never_fail_and_apply_whole(served) -> None:
    wait_for(lambda: served.http.get("/api/v1/state").json()["frames"]["frames_fused"] > 3, 20, "live clouds")

    def put(i: int) -> int:
        body = {"layers": {"live": bool(i % 2), "trail": bool(i % 3)}, "point_size_m": 0.005 + 0.001 * (i % 5)}
        return served.http.put("/api/v1/view", json=body).status_code

    with concurrent.futures.ThreadPoolExecutor(16) as pool:
        codes = list(pool.map(put, range(500)))
    assert all(c == 200 for c in codes), {c: codes.count(c) for c in set(codes)}
    served.http.put("/api/v1/view", json={"layers": {"live": True, "trail": True}, "point_size_m": 0.012})
    layers = served.http.get("/api/v1/state").json()["layers"]
    assert layers["live"] and layers["trail"]


# ---------------------------------------------------------------- token
def test_camera_mode_needs_the_token_where_one_is_set(guarded) -> None:
    body = {"mode": "follow", "console_tag": "abcdefgh12"}
    r = guarded.http.put("/api/v1/camera", json=body)
    assert r.status_code == 401
    r = guarded.http.put("/api/v1/camera", json=body, headers={"Authorization": "Bearer s3cret-token"})
    assert r.status_code == 503  # authorised; this server runs without the 3D view
    r = guarded.http.put("/api/v1/camera", json={"mode": "follow", "client_id": 0},
                         headers={"Authorization": "Bearer s3cret-token"})
    assert r.status_code == 422  # guessable viser client ids are not an address any more


def test_start_up_link_token_becomes_a_cookie_that_drives(guarded) -> None:
    with httpx.Client(base_url=guarded.url, headers={"Content-Type": "application/json"}) as browser:
        assert browser.post("/api/v1/lease/acquire", json={"holder": "b"}).status_code == 401
        wrong = browser.get("/?token=guess", follow_redirects=False)
        assert wrong.status_code == 303 and "rf_token" not in wrong.headers.get("set-cookie", "")
        r = browser.get("/?token=s3cret-token", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        cookie = r.headers["set-cookie"].lower()
        assert "httponly" in cookie and "samesite=strict" in cookie
        assert browser.get("/api/v1/config/console").json()["token_cookie"] is True
        r = browser.post("/api/v1/lease/acquire", json={"holder": "b"})
        assert r.status_code == 200
        lease_id = r.json()["lease_id"]

        async def ws_with_cookie() -> bool:
            cookie_header = f"rf_token={browser.cookies['rf_token']}"
            async with websockets.connect(guarded.ws_url, additional_headers={"Cookie": cookie_header}) as ws:
                await ws.send(json.dumps({"type": "acquire", "holder": "ws"}))
                while True:
                    m = json.loads(await ws.recv())
                    if m["type"] == "lease":
                        return "held by" in m.get("error", "")  # authorised: refused only for the lease

        assert asyncio.run(ws_with_cookie())
        assert browser.post("/api/v1/lease/release", json={"lease_id": lease_id}).status_code == 200


def test_openapi_shows_the_bearer_scheme_and_the_real_error_bodies(served) -> None:
    spec = served.http.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    drive = spec["paths"]["/api/v1/drive"]["post"]
    assert {"HTTPBearer": []} in drive["security"]
    assert drive["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith("/ValidationErrorBody")
    for code in ("401", "409", "415", "503"):
        assert drive["responses"][code]["content"]["application/json"]["schema"]["$ref"].endswith("/ErrorBody")
    r = served.http.post("/api/v1/drive", json={"lease_id": "x", "linear_mps": "fast", "angular_rps": 0})
    body = r.json()
    assert r.status_code == 422 and isinstance(body["detail"], str) and body["errors"][0]["loc"][-1] == "linear_mps"


# ---------------------------------------------------------------- bounds
def test_non_ascii_lease_ids_are_refused_not_server_errors(served) -> None:
    r = served.http.post("/api/v1/lease/acquire", json={"holder": "pytest"})
    lease_id = r.json()["lease_id"]
    try:
        r = served.http.post("/api/v1/drive", json={"lease_id": "é", "linear_mps": 0.01, "angular_rps": 0.0})
        assert r.status_code == 409
        r = served.http.post("/api/v1/lease/release", content=b'{"lease_id": "\\ud800\\u00e9"}')  # lone surrogate
        assert r.status_code in (409, 422)
        assert lease_holder(served) == "pytest"
    finally:
        served.http.post("/api/v1/lease/release", json={"lease_id": lease_id})


def test_render_is_bounded(served) -> None:
    look = {"view": "look_at", "eye_x": -1.5, "eye_y": 0.7, "eye_z": 0.3, "target_x": 0, "target_y": 0, "target_z": 0}
    r = served.http.get("/api/v1/render", params={**look, "width": 4096, "height": 4096})
    assert r.status_code == 422 and "budget" in r.json()["detail"]
    for big in ("1e308", "-1e308"):
        r = served.http.get("/api/v1/render", params={**look, "eye_x": big, "width": 32, "height": 32})
        assert r.status_code == 422, r.text
        r = served.http.get("/api/v1/render", params={"view": "pose", "x": 0, "y": 0, "z": 0, "qw": big, "qx": 0,
                                                      "qy": 0, "qz": 0, "width": 32, "height": 32})
        assert r.status_code == 422, r.text

    def render(_: int) -> httpx.Response:
        return served.http.get("/api/v1/render", params={**look, "width": 64, "height": 64})

    with concurrent.futures.ThreadPoolExecutor(6) as pool:
        responses = list(pool.map(render, range(6)))
    codes = sorted(r.status_code for r in responses)
    assert 200 in codes and 429 in codes and set(codes) <= {200, 429}, codes
    assert all(r.headers["Retry-After"] == "1" for r in responses if r.status_code == 429)


def test_a_console_that_stops_reading_is_disconnected_and_its_lease_released(served) -> None:
    """A client that keeps writing (touching its lease) but never reads: its TCP window closes, the
    server's keepalive ping goes unanswered, and after `ws_ping_interval_s + ws_ping_timeout_s` the
    server cuts it off, which releases its lease and stops its robot. Without the cut its lease
    would be held for ever (the kernel buffers megabytes of telemetry before a send blocks)."""
    arbiter = served.runtime.arbiter
    host, port = "127.0.0.1", int(served.url.rsplit(":", 1)[1])

    async def stalled_client() -> float:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # before connect: a small window
        sock.connect((host, port))
        ws = await websockets.connect(f"ws://{host}:{port}/api/v1/teleop", sock=sock, max_queue=1)
        ws.transport.pause_reading()  # never read again: the server's sends pile up
        opened = time.monotonic()
        try:
            while time.monotonic() - opened < 40:
                await ws.send(json.dumps({"type": "acquire", "holder": "stalled"}))  # holds/refreshes the lease
                await asyncio.sleep(0.5)
                if time.monotonic() - opened > 2 and lease_holder(served) is None:
                    return time.monotonic() - opened
        except (websockets.ConnectionClosed, OSError):  # the server cut the connection
            wait_for(lambda: lease_holder(served) is None, 5, "the lease to be released")
            return time.monotonic() - opened
        finally:
            ws.transport.abort()
        raise AssertionError("a console that stopped reading still holds its lease after 40 s")

    assert lease_holder(served) is None
    held_s = asyncio.run(stalled_client())
    assert held_s < 40
    assert arbiter.state().command.is_zero


# ---------------------------------------------------------------- logs
def test_log_lines_escape_control_characters(caplog) -> None:
    assert escape_control("ok name") == "ok name"
    assert escape_control("a\nb\r\x1b[31m\u202ec") == "a\\x0ab\\x0d\\x1b[31m\\u202ec"
    record = logging.LogRecord("rf", logging.WARNING, __file__, 1, "e-stop latched: %s",
                               ("x\n2026-12-16 INFO fake: reset\x1b[2J",), None)
    line = SafeFormatter("%(levelname)s %(message)s").format(record)
    assert "\n" not in line and "\x1b" not in line and "\\x0a2026-12-16 INFO fake" in line
