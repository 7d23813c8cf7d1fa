"""The teleop websocket's message handling, in process: the real app over Starlette's test client.

The app's runtime is not started (no arbiter thread, no simulator): a recording link shows what the
handler made the arbiter send, and the arbiter's topics what it took. tests/test_server_api.py
drives the same endpoint over a real socket against the simulator.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import pathlib
import time
from collections.abc import Iterator

import pytest
from starlette.testclient import TestClient

from rf.config import parse_config
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from support import RecordingLink, local_test_client, wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
CONFIG = {"link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
          "scene": {"enabled": False}, "server": {"state_rate_hz": 20}}
TOKEN = "s3cret-token"


class Console:
    """One websocket client; `reply()` skips the telemetry stream's state messages."""

    def __init__(self, ws) -> None:
        self.ws = ws

    def send(self, message: dict | str) -> None:
        self.ws.send_text(message if isinstance(message, str) else json.dumps(message))

    def reply(self) -> dict:
        # The state stream (20 Hz) keeps arriving: 20 of them without a reply is 1 s of silence. (A
        # bound in messages, not seconds: a loaded machine slows the stream with the replies.)
        for _ in range(20):
            message = self.ws.receive_json()
            if message["type"] != "state":
                return message
        raise AssertionError("no reply within 20 state messages (1 s)")

    def acquire(self, holder: str = "desk") -> dict:
        self.send({"type": "acquire", "holder": holder})
        return self.reply()

    def joy(self, seq: int, linear: float = 1.0, client_time_ms: float | None = None) -> dict:
        stamp = time.perf_counter() * 1e3 if client_time_ms is None else client_time_ms
        self.send({"type": "joy", "seq": seq, "client_time_ms": stamp, "linear": linear, "angular": 0.0,
                   "deadman": True})
        return self.reply()


@pytest.fixture
def app_of():
    """(app, runtime, link) for a loopback policy or, with `guarded=True`, a token one."""
    made = []

    def make(guarded: bool = False, server: dict | None = None, teleop: dict | None = None):
        """`server`, `teleop`: settings over CONFIG's (e.g. open_viewing, watchdog_s)."""
        link = RecordingLink()
        link.start()
        config = {**CONFIG, "server": {**CONFIG["server"], **(server or {})}}
        if teleop is not None:
            config["teleop"] = teleop
        runtime = Runtime(parse_config(config, REPO / "configs"), link=link, with_viewer=False)
        auth = AuthPolicy(TOKEN, loopback=False) if guarded else AuthPolicy(None, loopback=True)
        made.append(runtime)
        return create_app(runtime, auth, manage_runtime=False), runtime, link

    yield make
    for runtime in made:
        runtime.arbiter.close()


@pytest.fixture
def rig(app_of):
    app, runtime, link = app_of()
    with local_test_client(app) as client:
        yield client, runtime, link


def connect(client: TestClient, query: str = ""):
    # Absolute: Starlette sends "Host: testserver" for a relative one, which the browser guard refuses.
    return client.websocket_connect("ws://127.0.0.1/api/v1/teleop" + query)


@contextlib.contextmanager
def holding_the_lease(client: TestClient, topic=None) -> Iterator[tuple[Console, list]]:
    """A console that has taken the lease as "desk", and everything `topic` (one of the arbiter's,
    if given) publishes from before it connected."""
    seen = []
    if topic is not None:
        topic.subscribe(seen.append)
    with connect(client) as ws:
        console = Console(ws)
        console.acquire()
        yield console, seen


def test_acquire_joy_ack_and_release(rig) -> None:
    client, runtime, link = rig
    taken = []
    runtime.arbiter.targets.subscribe(taken.append)
    with connect(client) as ws:
        console = Console(ws)
        console.send({"type": "acquire", "holder": "desk"})
        lease = console.reply()
        lease_id = lease.pop("lease_id")  # the page names it in its study actions and e-stops
        assert lease == {"type": "lease", "holder": "desk", "ok": True, "timeout_s": 3.0}
        assert runtime.arbiter.holds_lease(lease_id)
        assert runtime.arbiter.lease_holder == "desk"
        ack = console.joy(4, client_time_ms=1234.5)
        assert ack == {"type": "ack", "seq": 4, "client_time_ms": 1234.5, "ok": True}
        assert [t.seq for t in taken] == [4] and taken[0].linear_mps > 0 and taken[0].received_s > 0
        assert taken[0].deadman is True
        console.send({"type": "acquire", "holder": "desk-again"})  # a repeated ask: still ours
        again = console.reply()
        assert again.pop("lease_id") == lease_id  # already its own: the same lease
        assert again == {"type": "lease", "holder": "desk-again", "ok": True, "timeout_s": 3.0}
        assert runtime.arbiter.lease_holder == "desk"
        console.send({"type": "release"})
        assert console.reply() == {"type": "lease", "ok": False, "released": True}
        assert runtime.arbiter.lease_holder is None and link.sent[-1].is_zero
        assert console.joy(5)["ok"] is False  # no lease any more
        console.send({"type": "release"})  # releasing again is harmless
        assert console.reply() == {"type": "lease", "ok": False, "released": True}


def test_a_second_console_cannot_take_or_use_the_lease(rig) -> None:
    client, runtime, link = rig
    with connect(client) as driver_ws, connect(client) as watcher_ws:
        driver, watcher = Console(driver_ws), Console(watcher_ws)
        driver.send({"type": "acquire", "holder": "driver"})
        assert driver.reply()["ok"]
        watcher.send({"type": "acquire", "holder": "watcher"})
        refused = watcher.reply()
        assert refused["type"] == "lease" and refused["ok"] is False and "held by 'driver'" in refused["error"]
        ack = watcher.joy(1)
        assert ack["ok"] is False and "held by 'driver', not by this client" in ack["error"]
        watcher.send({"type": "release"})  # the watcher holds nothing: the driver keeps the lease
        assert watcher.reply() == {"type": "lease", "ok": False, "released": True}
        assert runtime.arbiter.lease_holder == "driver"
        assert driver.joy(2)["ok"] is True


def test_closing_the_connection_releases_and_stops(rig) -> None:
    client, runtime, link = rig
    with holding_the_lease(client) as (console, _):
        console.joy(1)
        sent_before = len(link.sent)
    deadline = time.monotonic() + 5.0
    while runtime.arbiter.lease_holder is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert runtime.arbiter.lease_holder is None
    assert len(link.sent) > sent_before and link.sent[-1].is_zero


def test_a_watcher_disconnecting_leaves_the_driver_alone(rig) -> None:
    client, runtime, link = rig
    with connect(client) as driver_ws:
        driver = Console(driver_ws)
        driver.acquire("driver")
        with connect(client) as watcher_ws:
            Console(watcher_ws).send({"type": "ping", "seq": 1})
            Console(watcher_ws).reply()
        time.sleep(0.1)
        assert runtime.arbiter.lease_holder == "driver"
        assert driver.joy(3)["ok"] is True


def test_stop_and_estop_act_before_any_validation(rig) -> None:
    client, runtime, link = rig
    with holding_the_lease(client, runtime.arbiter.sent) as (console, sent):
        console.joy(1)
        console.send({"type": "stop", "seq": "not-a-number", "extra": True})
        console.send({"type": "ping", "seq": 2})
        assert console.reply()["type"] == "pong"  # no error came before it
        assert link.sent[-1].is_zero and sent[-1].reason == "stop"
        assert runtime.arbiter.lease_holder == "desk"  # stop keeps the lease
        console.send({"type": "estop", "reason": 7, "seq": -1})
        console.send({"type": "ping", "seq": 3})
        assert console.reply() == {"type": "pong", "seq": 3, "client_time_ms": None}
        state = runtime.arbiter.state()
        assert state.estop and state.estop_reason == "console e-stop" and sent[-1].reason == "estop"
        ack = console.joy(4)
        assert ack["ok"] is False and "e-stop is latched" in ack["error"]


def test_ping_answers_pong_without_a_lease(rig) -> None:
    client, _, _ = rig
    with connect(client) as ws:
        console = Console(ws)
        console.send({"type": "ping", "seq": 9, "client_time_ms": 77.0})
        assert console.reply() == {"type": "pong", "seq": 9, "client_time_ms": 77.0}


@pytest.mark.parametrize("text, error", [
    ("not json", "not JSON: Expecting value"),
    ("[1, 2]", "Input should be a valid dictionary or instance of SimpleMessage"),
    ('{"type": "warp"}', "type: Input should be 'release', 'ping' or 'estop_reset'"),
    ('{"type": "joy", "seq": 3, "client_time_ms": 0, "linear": 2.0, "angular": 0, "deadman": true}',
     "linear: Input should be less than or equal to 1"),
    ('{"type": "joy", "seq": 3, "client_time_ms": NaN, "linear": 0.5, "angular": 0, "deadman": true}',
     "client_time_ms: Input should be a finite number"),
    ('{"type": "joy", "seq": 3, "client_time_ms": -Infinity, "linear": 0.5, "angular": 0, "deadman": true}',
     "client_time_ms: Input should be a finite number"),
])
def test_malformed_messages_answer_an_error_naming_the_problem(rig, text: str, error: str) -> None:
    client, runtime, link = rig
    with holding_the_lease(client, runtime.arbiter.targets) as (console, taken):
        console.send(text)
        reply = console.reply()
        assert reply["type"] == "error" and reply["error"].startswith(error), reply
        assert reply.get("seq") == (3 if '"seq": 3' in text else None)
        assert console.joy(5)["ok"] is True  # the connection carries on
    assert [t.seq for t in taken] == [5]


def test_a_binary_frame_answers_an_error_and_the_connection_carries_on(rig) -> None:
    client, runtime, _ = rig
    with holding_the_lease(client, runtime.arbiter.targets) as (console, taken):
        for _ in range(2):  # each one answered, none ends the connection
            console.ws.send_bytes(b'{"type": "joy"}')
            assert console.reply() == {"type": "error", "error": "binary frames are not accepted: send JSON text"}
        assert console.joy(5)["ok"] is True
    assert [t.seq for t in taken] == [5]


def test_late_input_is_refused_and_the_check_survives_bad_stamps(rig) -> None:
    client, runtime, link = rig
    with holding_the_lease(client, runtime.arbiter.targets) as (console, taken):
        now_ms = time.perf_counter() * 1e3
        assert console.joy(1, client_time_ms=now_ms)["ok"] is True
        console.send(json.dumps({"type": "joy", "seq": 2, "client_time_ms": math.nan, "linear": 1.0,
                                 "angular": 0.0, "deadman": True}))
        assert console.reply()["type"] == "error"
        late = console.joy(3, client_time_ms=now_ms - 1000.0)
        assert late["ok"] is False and late["error"].startswith("input arrived 1") and "beyond the 300 ms watchdog" in late["error"]
        assert console.joy(4, client_time_ms=time.perf_counter() * 1e3 - 250.0)["ok"] is True  # within the watchdog
    assert [t.seq for t in taken] == [1, 4]


@pytest.fixture
def guarded(app_of):
    app, runtime, link = app_of(guarded=True)
    with local_test_client(app) as client:
        yield client, runtime, link


def test_without_the_token_a_console_can_only_stop(guarded) -> None:
    """With a token set, a socket without it gets no telemetry and may only stop and e-stop (with
    `server.open_viewing` it may watch: tests/test_token_mode.py)."""
    client, runtime, link = guarded
    refusal = {"type": "error", "error": "a valid token is required: without it this socket takes stop and e-stop only"}
    for query in ("", "?token=wrong"):
        with connect(client, query) as ws:
            console = Console(ws)
            console.send({"type": "acquire", "holder": "desk"})
            assert ws.receive_json() == refusal  # the first message: no state came before it
            assert runtime.arbiter.lease_holder is None
    with connect(client, f"?token={TOKEN}") as ws:
        driver = Console(ws)
        driver.send({"type": "acquire", "holder": "desk"})
        assert driver.reply()["ok"] is True
        with connect(client) as watcher_ws:  # even holding nothing, no token means no driving
            watcher = Console(watcher_ws)
            watcher.send({"type": "joy", "seq": 1, "client_time_ms": 0.0, "linear": 1.0, "angular": 0.0, "deadman": True})
            assert watcher_ws.receive_json() == refusal
            watcher.send({"type": "estop"})  # ...but its e-stop latches
            wait_for(lambda: runtime.arbiter.state().estop, 5, "the tokenless e-stop to latch")


def test_the_state_stream_says_who_holds_the_lease(rig) -> None:
    client, runtime, link = rig
    with connect(client) as ws:
        ws.send_text(json.dumps({"type": "acquire", "holder": "desk"}))
        for _ in range(40):
            message = ws.receive_json()
            if message["type"] == "state" and message["you_hold_lease"]:
                break
        assert message["you_hold_lease"] and message["lease_holder"] == "desk"


# ---------------------------------------------------------------------------------- REST refusals
def test_rest_refusals_map_to_their_status_codes(rig) -> None:
    client, runtime, link = rig
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "rest"}).json()["lease_id"]
    body = {"lease_id": lease_id, "linear_mps": 0.01, "angular_rps": 0.0}
    beyond = client.post("/api/v1/drive", json={**body, "linear_mps": -0.06})
    assert beyond.status_code == 422 and beyond.json()["detail"].startswith("linear_mps must be a finite number within")
    wrong = client.post("/api/v1/drive", json={**body, "lease_id": "guess"})
    assert wrong.status_code == 409 and "not by this client" in wrong.json()["detail"]
    link._set_status(link.status.state.DISCONNECTED, "cable")
    down = client.post("/api/v1/drive", json=body)
    assert down.status_code == 503 and down.json()["detail"] == "robot link is disconnected: cable"
    link.start()
    assert client.post("/api/v1/estop").status_code == 200
    latched = client.post("/api/v1/drive", json=body)
    assert latched.status_code == 409 and latched.json()["detail"].startswith("e-stop is latched (operator)")
    not_holder = client.post("/api/v1/estop/reset")
    assert not_holder.status_code == 409 and "only the driver may reset" in not_holder.json()["detail"]
    assert client.post("/api/v1/estop/reset", json={"lease_id": lease_id}).status_code == 200
    assert client.post("/api/v1/drive", json=body).status_code == 200


@pytest.mark.parametrize("body, reason", [
    (None, "operator"), ("", "operator"), ('{"reason": "bumper"}', "bumper"), ('{"reason": ""}', "operator"),
    ('{"reason": 5}', "5"), ('{"reason": "%s"}' % ("x" * 300), "x" * 200), ("[1]", "operator"), ("nope", "operator"),
])
def test_rest_estop_takes_its_reason_from_any_body(rig, body: str | None, reason: str) -> None:
    client, runtime, link = rig
    r = client.post("/api/v1/estop", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 200 and r.json() == {"ok": True, "detail": "e-stop latched"}
    state = runtime.arbiter.state()
    assert state.estop and state.estop_reason == reason and link.sent[-1].is_zero


# A RuntimeError (starlette's for a socket gone, here a bug) and any other exception: both a failure.
@pytest.mark.parametrize("error", [RuntimeError, ValueError])
def test_a_failing_handler_stops_the_robot_and_closes_with_1011_server_error(rig, monkeypatch, error) -> None:
    from starlette.websockets import WebSocketDisconnect

    from server.routes import teleop_ws

    client, runtime, link = rig
    handle = teleop_ws._Session.handle

    async def failing(self, text: str, received_s: float) -> None:
        if "boom" in text:
            raise error("handler bug")
        await handle(self, text, received_s)

    monkeypatch.setattr(teleop_ws._Session, "handle", failing)
    with holding_the_lease(client) as (console, _):
        console.joy(1)
        console.send("boom")
        with pytest.raises(WebSocketDisconnect) as closed:
            for _ in range(40):
                console.ws.receive_json()
        assert (closed.value.code, closed.value.reason) == (1011, "server error")
    assert runtime.arbiter.lease_holder is None and link.sent[-1].is_zero


def test_a_console_not_reading_its_replies_is_closed_with_1008_and_its_robot_stopped(app_of, monkeypatch,
                                                                                    caplog) -> None:
    """A reply whose send outlasts SEND_TIMEOUT_S (the console's buffer full: here the ASGI send of
    the pong never returns) ends the connection as the state stream does: the robot stopped, the
    lease released, a warning, and the close frame 1008 "not reading" (not 1011, not none)."""
    from starlette.websockets import WebSocketDisconnect

    from server.routes import teleop_ws

    monkeypatch.setattr(teleop_ws, "SEND_TIMEOUT_S", 0.2)
    app, runtime, link = app_of()

    async def stalling_pongs(scope, receive, send):
        async def stalling_send(message) -> None:
            if message["type"] == "websocket.send" and '"pong"' in (message.get("text") or ""):
                await asyncio.Event().wait()  # never drains (cancelled by the session's timeout)
            await send(message)

        await app(scope, receive, stalling_send)

    with local_test_client(stalling_pongs) as client, holding_the_lease(client) as (console, _):
        console.joy(1)
        console.send({"type": "ping", "seq": 2})
        with pytest.raises(WebSocketDisconnect) as closed:
            for _ in range(100):  # the state stream's messages until the close
                console.ws.receive_json()
        assert (closed.value.code, closed.value.reason) == (1008, "not reading")
    assert runtime.arbiter.lease_holder is None and link.sent[-1].is_zero
    assert [(r.levelname, r.getMessage()) for r in caplog.records if r.name == teleop_ws.log.name] == [
        ("WARNING", "a console stopped reading its replies for 0 s: disconnected")]


def test_a_robot_not_served_is_an_error_and_the_close_code_4404_in_either_form(rig) -> None:
    from starlette.websockets import WebSocketDisconnect

    client, runtime, _ = rig
    name = "r" * 100  # a long name: the close reason is the message's first 120 characters
    message = f"no robot named {name!r} is served here; robots: {runtime.name}"
    for path in (f"/api/v1/robots/{name}/teleop", f"/api/v1/teleop?robot={name}"):
        with client.websocket_connect("ws://127.0.0.1" + path) as ws:
            assert ws.receive_json() == {"type": "error", "error": message}, path
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_json()
        assert (closed.value.code, closed.value.reason) == (4404, message[:120]), path
    for path in (f"/api/v1/robots/{runtime.name}/teleop", f"/api/v1/teleop?robot={runtime.name}"):
        with client.websocket_connect("ws://127.0.0.1" + path) as ws:  # the served robot, by its name
            ws.send_text(json.dumps({"type": "ping", "seq": 1}))
            assert Console(ws).reply()["type"] == "pong", path


def test_a_client_gone_between_two_receives_is_no_failure_and_its_lease_is_released(rig, monkeypatch, caplog) -> None:
    """Starlette raises WebSocketDisconnected (a RuntimeError) for a receive after it has seen the
    client's disconnect: that is a console leaving, not the server failing (no error logged)."""
    from starlette.websockets import WebSocketState

    from server.routes import teleop_ws

    client, runtime, link = rig
    receive = teleop_ws.receive_text

    async def then_gone(websocket) -> str:
        text = await receive(websocket)
        if "leave" in text:  # the disconnect seen meanwhile (by starlette, as on a client's close)
            websocket.client_state = WebSocketState.DISCONNECTED
            return await receive(websocket)
        return text

    monkeypatch.setattr(teleop_ws, "receive_text", then_gone)
    with holding_the_lease(client) as (console, _):
        console.joy(1)
        console.send("leave")
        wait_for(lambda: runtime.arbiter.lease_holder is None, 5.0, "the lease to be released")
    assert link.sent[-1].is_zero
    assert not [r for r in caplog.records if "teleop websocket failed" in r.getMessage()]


def test_a_failure_after_the_socket_closed_ends_the_route_quietly(rig, monkeypatch) -> None:
    """The 1011 close after a failure is best effort: on a socket already closed (here by the
    failing handler itself) it raises inside the route, and nothing escapes it."""
    from starlette.websockets import WebSocketDisconnect

    from server.routes import teleop_ws

    client, runtime, link = rig
    handle = teleop_ws._Session.handle

    async def close_then_fail(self, text: str, received_s: float) -> None:
        if "boom" in text:
            await self.ws.close(code=1000)
            raise ValueError("handler bug after the close")
        await handle(self, text, received_s)

    monkeypatch.setattr(teleop_ws._Session, "handle", close_then_fail)
    with holding_the_lease(client) as (console, _):  # exits cleanly only if the route raised nothing
        console.send("boom")
        with pytest.raises(WebSocketDisconnect) as closed:
            for _ in range(40):
                console.ws.receive_json()
        assert closed.value.code == 1000
    assert runtime.arbiter.lease_holder is None and link.sent[-1].is_zero


def test_the_handler_refuses_a_non_finite_stamp_without_relying_on_the_schema(rig, monkeypatch) -> None:
    """Were the schema ever to let NaN through, the late-input check still refuses it."""
    from server.models import JoystickMessage
    from server.routes import teleop_ws

    class Lenient(JoystickMessage):
        model_config = {**JoystickMessage.model_config, "allow_inf_nan": True}

    monkeypatch.setitem(teleop_ws._MESSAGES, "joy", Lenient)
    client, runtime, link = rig
    with holding_the_lease(client) as (console, _):
        console.send(json.dumps({"type": "joy", "seq": 1, "client_time_ms": math.nan, "linear": 1.0,
                                 "angular": 0.0, "deadman": True}))
        ack = console.reply()  # valid JSON: the non-finite stamp is echoed as null
        assert ack["ok"] is False and ack["client_time_ms"] is None
        assert "client_time_ms must be a finite number of milliseconds, not nan" in ack["error"]
        now_ms = time.perf_counter() * 1e3
        assert console.joy(2, client_time_ms=now_ms)["ok"] is True
        assert console.joy(3, client_time_ms=now_ms - 1000.0)["ok"] is False  # the check is still on


class FakeSocket:
    """Just enough of a Starlette WebSocket for `_Session.handle`: replies land in `sent`."""

    def __init__(self, app, query_string: bytes = b"") -> None:
        self.app = app
        self.query_params: dict = {}
        self.cookies: dict = {}
        self.scope: dict = {"type": "websocket", "headers": [], "query_string": query_string}
        self.client = None  # no peer address (the audit log says "unknown")
        self.sent: list[dict] = []

    async def send_text(self, text: str) -> None:
        self.sent.append(json.loads(text))


def test_late_means_more_than_the_watchdog_to_the_tenth_of_a_millisecond(app_of) -> None:
    from server.routes.teleop_ws import _Session

    app, runtime, link = app_of()
    socket = FakeSocket(app)
    session = _Session(socket, runtime, app.state.shared_state)  # type: ignore[arg-type]

    async def run() -> None:
        await session.handle(json.dumps({"type": "acquire", "holder": "desk"}), 10.0)
        joy = {"type": "joy", "linear": 1.0, "angular": 0.0, "deadman": True}
        await session.handle(json.dumps({**joy, "seq": 1, "client_time_ms": 0.0}), 10.0)  # offset 10 000 ms
        # Arrival − stamp, above the least so far (+1 ms per s of creep): exactly 300 ms is still in
        # time (like the arbiter's own expiry), 300.2 ms is late, 297.8 ms is not.
        await session.handle(json.dumps({**joy, "seq": 2, "client_time_ms": 699.0}), 11.0)
        await session.handle(json.dumps({**joy, "seq": 3, "client_time_ms": 1697.8}), 12.0)
        await session.handle(json.dumps({**joy, "seq": 4, "client_time_ms": 2699.2}), 13.0)

    asyncio.run(run())
    acks = [m for m in socket.sent if m["type"] == "ack"]
    assert [a["ok"] for a in acks] == [True, True, False, True], acks
    assert acks[2]["error"] == "input arrived 300 ms late (beyond the 300 ms watchdog): ignored"


# ------------------------------------------------- one session in process: audit, e-stop, refusals
JOY = {"type": "joy", "seq": 1, "client_time_ms": 0.0, "linear": 1.0, "angular": 0.0, "deadman": True}


def session_of(app, runtime, query_string: bytes = b""):
    """A `_Session` on a FakeSocket (no peer address: its sender is "teleop unknown ...")."""
    from server.routes.teleop_ws import _Session

    socket = FakeSocket(app, query_string)
    return _Session(socket, runtime, app.state.shared_state), socket  # type: ignore[arg-type]


def handled(session, *messages: dict) -> list[dict]:
    """Hand `messages` to the session in order; its replies to them. All are stamped 0 ms and
    received at 10 s, so none is ever late."""
    first = len(session.ws.sent)

    async def run() -> None:
        for message in messages:
            await session.handle(json.dumps(message), 10.0)

    asyncio.run(run())
    return session.ws.sent[first:]


def audited(caplog: pytest.LogCaptureFixture) -> list[tuple[str, str, str | None]]:
    """(action, outcome, holder) of each audit record so far, oldest first."""
    return [(r.audit, r.outcome, r.holder) for r in caplog.records if r.name == "rf.audit"]


def test_console_driving_is_audited_at_its_edges_with_the_lease_holder(app_of, caplog) -> None:
    """drive.start when accepted input first moves the robot, drive.stop when it no longer does
    (the release), nothing for the input in between, for a centred stick or for refused input."""
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of()
    session, _ = session_of(app, runtime)
    handled(session, {"type": "stop"})  # no lease yet: the stop is no holder's
    handled(session, {"type": "acquire", "holder": "desk"})
    assert audited(caplog) == [("stop", "ok", None), ("lease.acquire", "ok", "desk")]
    caplog.clear()
    centred = handled(session, {**JOY, "linear": 0.0})  # deadman held, stick centred: not driving
    assert centred[0]["ok"] is True and audited(caplog) == []
    acks = handled(session, {**JOY, "seq": 2}, {**JOY, "seq": 3})  # forward at full stick, twice
    assert [a["ok"] for a in acks] == [True, True]
    assert audited(caplog) == [("drive.start", "ok", "desk")]  # once, on the edge
    handled(session, {"type": "stop"}, {"type": "release"})
    assert audited(caplog) == [("drive.start", "ok", "desk"), ("stop", "ok", "desk"),
                               ("drive.stop", "ok", "desk"), ("lease.release", "ok", "desk")]
    caplog.clear()
    refused = handled(session, {**JOY, "seq": 4})  # full stick, but no lease any more
    assert refused[0]["ok"] is False and audited(caplog) == []  # neither a start nor another stop
    session.close()  # nothing held: nothing to release
    assert audited(caplog) == []


def test_closing_a_session_releases_its_lease_once_and_audits_it(app_of, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of()
    idle, _ = session_of(app, runtime)
    handled(idle, {"type": "acquire", "holder": "desk"})
    caplog.clear()
    idle.close()  # held but never drove: a release, no drive.stop
    assert audited(caplog) == [("lease.release", "client gone", "desk")]
    assert runtime.arbiter.lease_holder is None and link.sent[-1].is_zero
    idle.close()  # a second close: nothing left to release or record
    assert audited(caplog) == [("lease.release", "client gone", "desk")]
    driver, _ = session_of(app, runtime)
    handled(driver, {"type": "acquire", "holder": "driver"}, JOY)
    caplog.clear()
    driver.close()  # gone while driving: the drive ends, then the lease
    assert audited(caplog) == [("drive.stop", "ok", "driver"), ("lease.release", "client gone", "driver")]
    assert runtime.arbiter.lease_holder is None


def test_a_refused_acquire_is_audited_with_the_label_asked_for(app_of, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of()
    driver, _ = session_of(app, runtime)
    watcher, _ = session_of(app, runtime)
    handled(driver, {"type": "acquire", "holder": "desk"})
    caplog.clear()
    reply = handled(watcher, {"type": "acquire", "holder": "watcher"})[0]
    assert reply["ok"] is False and "held by 'desk'" in reply["error"]
    assert audited(caplog) == [("lease.acquire", f"refused: {reply['error']}", "watcher")]
    watcher.close()  # it never held a lease: its going releases and records nothing
    assert audited(caplog) == [("lease.acquire", f"refused: {reply['error']}", "watcher")]
    assert runtime.arbiter.lease_holder == "desk"


def test_a_console_estop_is_credited_to_its_sender_and_says_whether_the_driver_pressed(app_of, caplog) -> None:
    """The press's sender (with its lease label when it is the driver's) goes into the e-stop's
    record of presses, `by_driver` into its event, and both, with the lease holder, into the audit."""
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of()
    events = []
    runtime.arbiter.events.subscribe(events.append)
    driver, _ = session_of(app, runtime)
    watcher, _ = session_of(app, runtime)
    handled(driver, {"type": "acquire", "holder": "desk"})
    caplog.clear()
    handled(driver, {"type": "estop"})
    handled(watcher, {"type": "estop"})
    state = runtime.arbiter.state()
    assert [(p.reason, p.sender) for p in state.estop_latches] == [
        ("console e-stop", "teleop unknown desk"), ("console e-stop", "teleop unknown")]
    assert [(e.data["sender"], e.data["by_driver"]) for e in events if e.kind == "estop"] == [
        ("teleop unknown desk", True), ("teleop unknown", False)]
    records = [r for r in caplog.records if r.name == "rf.audit"]
    assert [(r.audit, r.outcome, r.holder, r.reason, r.lease_holder) for r in records] == [
        ("estop", "ok", "desk", "console e-stop", "desk"), ("estop", "ok", None, "console e-stop", "desk")]


def test_the_driver_resets_the_estop_over_the_socket(app_of) -> None:
    app, runtime, link = app_of()
    driver, _ = session_of(app, runtime)
    handled(driver, {"type": "acquire", "holder": "desk"}, {"type": "estop"})
    assert runtime.arbiter.state().estop
    assert handled(driver, {"type": "estop_reset"}) == [{"type": "estop_reset", "ok": True}]
    assert not runtime.arbiter.state().estop


def test_without_the_token_a_reset_is_answered_in_its_own_shape(app_of) -> None:
    """The console and the headset read a reset's answer as {"type": "estop_reset", "ok", "error"}."""
    app, runtime, link = app_of(guarded=True)
    runtime.arbiter.estop("operator")
    tokenless, _ = session_of(app, runtime)
    assert handled(tokenless, {"type": "estop_reset"}) == [{
        "type": "estop_reset", "ok": False,
        "error": "a valid token is required: without it this socket takes stop and e-stop only"}]
    assert runtime.arbiter.state().estop


def test_open_viewing_without_the_token_watches_but_never_drives(app_of) -> None:
    """With `server.open_viewing` a tokenless socket passes the viewing check; the drive check
    still refuses its acquire and its joystick input (with the token, both are taken)."""
    app, runtime, link = app_of(guarded=True, server={"open_viewing": True})
    taken = []
    runtime.arbiter.targets.subscribe(taken.append)
    refusal = "a valid ?token= is required to drive from this address"
    viewer, _ = session_of(app, runtime)
    assert viewer.may_view and not viewer.authorised
    assert handled(viewer, {"type": "acquire", "holder": "viewer"}) == [{"type": "lease", "ok": False, "error": refusal}]
    assert runtime.arbiter.lease_holder is None
    driver, _ = session_of(app, runtime, f"token={TOKEN}".encode())
    assert handled(driver, {"type": "acquire", "holder": "desk"})[0]["ok"] is True
    viewer.lease_id = driver.lease_id  # even naming the live lease, the viewer's input is refused
    assert handled(viewer, JOY) == [{"type": "ack", "seq": 1, "client_time_ms": 0.0, "ok": False, "error": refusal}]
    assert handled(driver, {**JOY, "seq": 2})[0]["ok"] is True
    assert [t.seq for t in taken] == [2]


def test_late_input_is_refused_naming_the_configured_watchdog_in_ms(app_of) -> None:
    app, runtime, link = app_of(teleop={"watchdog_s": 0.6})
    session, socket = session_of(app, runtime)

    async def run() -> None:
        await session.handle(json.dumps({"type": "acquire", "holder": "desk"}), 10.0)
        await session.handle(json.dumps({**JOY, "client_time_ms": 0.0}), 10.0)  # offset 10 000 ms
        # Above the least offset so far, less its creep of 1 ms per s: 499 ms (in time), 698 ms (late).
        await session.handle(json.dumps({**JOY, "seq": 2, "client_time_ms": 500.0}), 11.0)
        await session.handle(json.dumps({**JOY, "seq": 3, "client_time_ms": 1300.0}), 12.0)

    asyncio.run(run())
    acks = [m for m in socket.sent if m["type"] == "ack"]
    assert [a["ok"] for a in acks] == [True, True, False], acks
    assert acks[2]["error"] == "input arrived 698 ms late (beyond the 600 ms watchdog): ignored"


def test_a_reply_that_is_not_json_is_refused_before_it_is_sent(app_of) -> None:
    """A NaN would reach the browser as invalid JSON: send raises instead and sends nothing."""
    app, runtime, link = app_of()
    session, socket = session_of(app, runtime)
    with pytest.raises(ValueError, match="not JSON compliant"):
        asyncio.run(session.send({"type": "pong", "client_time_ms": math.nan}))
    assert socket.sent == []


def test_a_console_that_stops_reading_is_a_slow_console_after_the_send_timeout(app_of, monkeypatch) -> None:
    from server.routes import teleop_ws

    class Stalled(FakeSocket):
        async def send_text(self, text: str) -> None:
            await asyncio.Event().wait()  # its send buffer never drains

    monkeypatch.setattr(teleop_ws, "SEND_TIMEOUT_S", 0.05)
    app, runtime, link = app_of()
    session = teleop_ws._Session(Stalled(app), runtime, app.state.shared_state)  # type: ignore[arg-type]

    async def send() -> None:  # the outer bound only ends a send that never times out by itself
        await asyncio.wait_for(session.send({"type": "pong"}), timeout=5.0)

    with pytest.raises(teleop_ws.SlowConsole):
        asyncio.run(send())


def reset_records(caplog: pytest.LogCaptureFixture) -> list[tuple[str, str, str | None, str, str]]:
    """(outcome, holder, client, message) of each estop.reset audit record so far, with its action."""
    return [(r.audit, r.outcome, r.holder, r.client, r.getMessage()) for r in caplog.records
            if r.name == "rf.audit" and r.audit == "estop.reset"]


def test_an_estop_reset_is_answered_audited_and_credited_for_each_sender(app_of, caplog) -> None:
    """The reset's reply ({"type": "estop_reset", "ok", "error"?}), its audit record (credited to
    the sender's own lease label, or none) and the sender named in the arbiter's estop_reset event:
    with no lease, by a socket not holding it, by the holder, and by a socket whose lease is gone."""
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of()
    events = []
    runtime.arbiter.events.subscribe(events.append)
    driver, _ = session_of(app, runtime)
    watcher, _ = session_of(app, runtime)

    def resets() -> list[str]:
        return [e.data["sender"] for e in events if e.kind == "estop_reset"]

    # Not latched, no lease: answered ok (nothing to unlatch), audited ok, no reset event.
    assert handled(watcher, {"type": "estop_reset"}) == [{"type": "estop_reset", "ok": True}]
    assert reset_records(caplog) == [("estop.reset", "ok", None, "unknown", "estop.reset ok by - from unknown")]
    assert resets() == []
    caplog.clear()
    # A lease held by another socket: refused naming the holder, still latched, audited with the refusal.
    handled(driver, {"type": "acquire", "holder": "desk"})
    runtime.arbiter.estop("operator")
    refusal = "the drive lease is held by 'desk', not by this client: only the driver may reset the e-stop"
    assert handled(watcher, {"type": "estop_reset"}) == [{"type": "estop_reset", "ok": False, "error": refusal}]
    assert runtime.arbiter.state().estop and resets() == []
    assert reset_records(caplog) == [("estop.reset", f"refused: {refusal}", None, "unknown",
                                      f"estop.reset refused: {refusal} by - from unknown")]
    caplog.clear()
    # The holder: unlatched, credited to its lease label, the event names the socket and the label.
    assert handled(driver, {"type": "estop_reset"}) == [{"type": "estop_reset", "ok": True}]
    assert not runtime.arbiter.state().estop and resets() == ["teleop unknown desk"]
    assert reset_records(caplog) == [("estop.reset", "ok", "desk", "unknown", "estop.reset ok by desk from unknown")]
    caplog.clear()
    # Released: the same socket (its label kept) holds nothing now, so nothing is credited to "desk".
    handled(driver, {"type": "release"})
    runtime.arbiter.estop("operator")
    assert handled(driver, {"type": "estop_reset"}) == [{"type": "estop_reset", "ok": True}]
    assert resets() == ["teleop unknown desk", "teleop unknown"]
    assert reset_records(caplog) == [("estop.reset", "ok", None, "unknown", "estop.reset ok by - from unknown")]


def test_a_lease_label_is_credited_only_while_its_lease_is_live(app_of, caplog) -> None:
    """A session that asked for "desk" but whose lease another socket has since taken (its own
    lease released by the arbiter, its lease_id stale) is credited with nothing."""
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of()
    first, _ = session_of(app, runtime)
    handled(first, {"type": "acquire", "holder": "desk"})
    runtime.arbiter.release_lease(first.lease_id)  # gone from under it (as by the lease timeout)
    second, _ = session_of(app, runtime)
    handled(second, {"type": "acquire", "holder": "other"})
    assert first.lease_id is not None and first.holder == "desk"  # the session still names it
    assert first._own_lease_label() is None and second._own_lease_label() == "other"
    assert first.sender == "teleop unknown" and second.sender == "teleop unknown other"


def test_without_the_token_an_open_viewing_socket_may_not_reset_the_estop(app_of, caplog) -> None:
    """It passes the viewing check, so the reset itself refuses it: no reset, the refusal audited."""
    caplog.set_level(logging.INFO, logger="rf.audit")
    app, runtime, link = app_of(guarded=True, server={"open_viewing": True})
    runtime.arbiter.estop("operator")
    viewer, _ = session_of(app, runtime)
    refusal = "a valid ?token= is required to reset the e-stop"
    assert handled(viewer, {"type": "estop_reset"}) == [{"type": "estop_reset", "ok": False, "error": refusal}]
    assert runtime.arbiter.state().estop
    assert reset_records(caplog) == [("estop.reset", f"refused: {refusal}", None, "unknown",
                                      f"estop.reset refused: {refusal} by - from unknown")]
