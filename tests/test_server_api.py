"""Control API and teleop websocket against a real uvicorn server driving the simulator."""

from __future__ import annotations

import asyncio
import json
import math
import pathlib
import time

import pytest
import websockets

from rf.config import ConfigError, load_config, parse_config
from rf.links.base import LinkState
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import RecordingLink, wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
SIM_CONFIG = {
    "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
    "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
    "scene": {"enabled": False},
    "server": {"state_rate_hz": 20},
}


Served = ThreadedServer


@pytest.fixture(scope="module")
def served():
    config = parse_config(SIM_CONFIG, REPO / "configs")
    s = Served(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    yield s
    s.close()


@pytest.fixture
def lease(served):
    """A fresh lease, the robot stopped and the e-stop clear around each test."""
    served.http.post("/api/v1/estop/reset")
    r = served.http.post("/api/v1/lease/acquire", json={"holder": "pytest"})
    assert r.status_code == 200, r.text
    lease_id = r.json()["lease_id"]
    yield lease_id
    served.http.post("/api/v1/stop")
    served.http.post("/api/v1/lease/release", json={"lease_id": lease_id})


def state(served) -> dict:
    r = served.http.get("/api/v1/state")
    assert r.status_code == 200
    return r.json()


def drive_for(served, lease_id: str, seconds: float, linear: float, angular: float = 0.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r = served.http.post("/api/v1/drive", json={"lease_id": lease_id, "linear_mps": linear,
                                                    "angular_rps": angular, "lifetime_s": 0.3})
        assert r.status_code == 200, r.text
        time.sleep(0.1)


def test_drive_moves_simulated_robot_along_heading(served, lease) -> None:
    before = state(served)["pose_world"]
    drive_for(served, lease, 1.5, 0.05)
    after = state(served)["pose_world"]
    dx, dy = after["x_m"] - before["x_m"], after["y_m"] - before["y_m"]
    heading = before["yaw_rad"]
    along = dx * math.cos(heading) + dy * math.sin(heading)
    assert along > 0.03, (before, after)  # ~1.5 s at up to 0.05 m/s, after the ramp
    assert abs(-dx * math.sin(heading) + dy * math.cos(heading)) < 0.01


def test_watchdog_zero_within_one_tick_of_silence(served) -> None:
    arbiter = served.runtime.arbiter
    sent = []
    unsubscribe = arbiter.sent.subscribe(sent.append)

    async def joystick() -> float:
        async with websockets.connect(served.ws_url) as ws:
            async def drain() -> None:  # keep reading so the state stream never backs up
                async for _ in ws:
                    pass

            reader = asyncio.create_task(drain())
            await ws.send(json.dumps({"type": "acquire", "holder": "joy"}))
            for seq in range(20):
                await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                          "linear": 1.0, "angular": 0.0, "deadman": True}))
                await asyncio.sleep(1 / 30)
            last_s = time.perf_counter()
            await asyncio.sleep(0.8)  # silent, connection still open: only the watchdog can stop it
            await ws.send(json.dumps({"type": "release"}))
            reader.cancel()
            return last_s

    try:
        served.http.post("/api/v1/estop/reset")
        last_input_s = asyncio.run(joystick())
    finally:
        unsubscribe()
    config = arbiter.config
    moving = [c for c in sent if c.command.linear_mps > 0]
    assert moving, "the joystick never moved the robot"
    last_taken_s = max(c.source.taken_s for c in moving)
    assert last_taken_s <= last_input_s
    late = [c for c in sent if c.sent_s > last_taken_s + config.watchdog_s + config.tick_s]
    assert late, "no commands were sent after the watchdog period"
    assert all(c.command.is_zero for c in late)
    assert late[0].reason == "stale"


def test_dropped_connection_stops_and_releases(served) -> None:
    arbiter = served.runtime.arbiter

    async def drive_then_vanish() -> None:
        ws = await websockets.connect(served.ws_url)
        await ws.send(json.dumps({"type": "acquire", "holder": "flaky"}))
        for seq in range(15):
            await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3, "linear": 1.0,
                                      "angular": 0.0, "deadman": True}))
            await asyncio.sleep(1 / 30)
        ws.transport.abort()  # no close handshake: the network went away

    served.http.post("/api/v1/estop/reset")
    asyncio.run(drive_then_vanish())
    wait_until = time.monotonic() + 2.0
    while arbiter.lease_holder is not None and time.monotonic() < wait_until:
        time.sleep(0.01)
    assert arbiter.lease_holder is None
    assert arbiter.state().command.is_zero


def test_second_client_cannot_drive_while_lease_held(served, lease) -> None:
    r = served.http.post("/api/v1/lease/acquire", json={"holder": "intruder"})
    assert r.status_code == 409 and "pytest" in r.json()["detail"]
    r = served.http.post("/api/v1/drive", json={"lease_id": "guessed", "linear_mps": 0.05, "angular_rps": 0.0})
    assert r.status_code == 409

    async def intruder() -> list[dict]:
        async with websockets.connect(served.ws_url) as ws:
            await ws.send(json.dumps({"type": "acquire", "holder": "ws-intruder"}))
            await ws.send(json.dumps({"type": "joy", "seq": 1, "client_time_ms": time.perf_counter() * 1e3, "linear": 1.0,
                                      "angular": 0.0, "deadman": True}))
            replies = []
            while len(replies) < 2:
                m = json.loads(await ws.recv())
                if m["type"] != "state":
                    replies.append(m)
            return replies

    lease_reply, ack = asyncio.run(intruder())
    assert lease_reply["type"] == "lease" and not lease_reply["ok"]
    assert ack["type"] == "ack" and ack["seq"] == 1 and not ack["ok"]
    assert state(served)["lease_holder"] == "pytest"
    assert state(served)["commanded_linear_mps"] == 0.0


def test_estop_refuses_drive_until_reset(served, lease) -> None:
    assert served.http.post("/api/v1/estop", json={"reason": "test"}).status_code == 200
    r = served.http.post("/api/v1/drive", json={"lease_id": lease, "linear_mps": 0.02, "angular_rps": 0.0})
    assert r.status_code == 409 and "e-stop" in r.json()["detail"]
    s = state(served)
    assert s["estop"] and s["commanded_linear_mps"] == 0.0
    assert served.http.post("/api/v1/estop/reset", json={"lease_id": lease}).status_code == 200
    r = served.http.post("/api/v1/drive", json={"lease_id": lease, "linear_mps": 0.02, "angular_rps": 0.0})
    assert r.status_code == 200


@pytest.mark.parametrize("body", ['{"why": "x"}', '{"reason": 5}', '{"reason": "%s"}' % ("x" * 500), "not json", "[1]"])
def test_estop_latches_whatever_the_body(served, body) -> None:
    """An e-stop is never refused: a malformed or over-long body still latches it."""
    try:
        r = served.http.post("/api/v1/estop", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 200
        s = state(served)
        assert s["estop"] and s["commanded_linear_mps"] == 0.0 and len(s["estop_reason"]) <= 200
    finally:
        served.http.post("/api/v1/estop/reset")


def test_websocket_estop_latches_despite_bad_fields(served) -> None:
    async def run() -> None:
        async with websockets.connect(served.ws_url) as ws:
            await ws.send(json.dumps({"type": "estop", "reason": 7, "seq": -1, "extra": True}))
            await ws.send(json.dumps({"type": "ping", "seq": 1}))  # answered after the e-stop was handled
            while json.loads(await ws.recv()).get("type") != "pong":
                pass

    try:
        asyncio.run(run())
        assert state(served)["estop"]
    finally:
        served.http.post("/api/v1/estop/reset")


@pytest.mark.parametrize(
    "body",
    [
        '{"lease_id": "%s", "linear_mps": NaN, "angular_rps": 0}',
        '{"lease_id": "%s", "linear_mps": Infinity, "angular_rps": 0}',
        '{"lease_id": "%s", "linear_mps": "0.01", "angular_rps": 0}',
        '{"lease_id": "%s", "linear_mps": 0.01, "angular_rps": 0, "turbo": true}',
        '{"lease_id": "%s", "linear_mps": 0.2, "angular_rps": 0}',
        '{"lease_id": "%s", "linear_mps": -0.2, "angular_rps": 0}',
        '{"lease_id": "%s", "linear_mps": 0.01, "angular_rps": 3.0}',
        '{"lease_id": "%s", "linear_mps": 0.01, "angular_rps": -3.0}',
        '{"lease_id": "%s", "linear_mps": 0.01, "angular_rps": 0, "lifetime_s": 30}',
        '{"lease_id": "%s", "linear_mps": 0.01, "angular_rps": 0, "lifetime_s": -1}',
        '{"lease_id": "%s"}',
        '[1, 2]',
    ],
)
def test_bad_drive_payload_is_422_and_changes_nothing(served, lease, body) -> None:
    before = state(served)
    payload = body % lease if "%s" in body else body
    r = served.http.post("/api/v1/drive", content=payload, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"]
    time.sleep(0.1)
    after = state(served)
    assert after["commanded_linear_mps"] == 0.0 and after["commanded_angular_rps"] == 0.0
    assert after["lease_holder"] == "pytest" and not after["estop"]
    assert after["max_linear_mps"] == before["max_linear_mps"]


def test_bad_websocket_messages_answer_errors_and_change_nothing(served, lease) -> None:
    async def run() -> list[dict]:
        async with websockets.connect(served.ws_url) as ws:
            for text in ["not json", '{"type": "joy", "seq": 1, "client_time_ms": 0, "linear": 2.0, '
                         '"angular": 0, "deadman": true}', '{"type": "warp"}']:
                await ws.send(text)
            errors = []
            while len(errors) < 3:
                m = json.loads(await ws.recv())
                if m["type"] == "error":
                    errors.append(m)
            return errors

    errors = asyncio.run(run())
    assert "JSON" in errors[0]["error"] and "linear" in errors[1]["error"] and errors[1]["seq"] == 1
    assert state(served)["commanded_linear_mps"] == 0.0


def test_caps_lowered_at_runtime_but_never_raised(served, lease) -> None:
    r = served.http.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.5, "max_angular_rps": 0.5})
    assert r.status_code == 422
    assert served.http.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.03, "max_angular_rps": 0.4}).status_code == 200
    assert state(served)["max_linear_mps"] == 0.03
    try:
        for linear, angular in ((0.04, 0.0), (-0.04, 0.0), (0.0, 0.45), (0.0, -0.45)):  # both signs, both axes
            r = served.http.post("/api/v1/drive", json={"lease_id": lease, "linear_mps": linear, "angular_rps": angular})
            assert r.status_code == 422, (linear, angular, r.text)
            assert "within" in r.json()["detail"]
        assert state(served)["commanded_linear_mps"] == 0.0 and state(served)["commanded_angular_rps"] == 0.0
    finally:
        served.http.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.05, "max_angular_rps": 0.5})


def test_goals_select_and_unknown_route(served) -> None:
    g = served.http.get("/api/v1/goals").json()
    assert set(g["routes"]) == {"A", "B", "C", "D"} and len(g["routes"]["A"]) == 3
    r = served.http.post("/api/v1/goals", json={"route": "A"})
    assert r.status_code == 200 and r.json()["active_route"] == "A" and r.json()["next_index"] == 0
    assert served.http.post("/api/v1/goals", json={"route": "Z"}).status_code == 422
    assert served.http.get("/api/v1/goals").json()["active_route"] == "A"


@pytest.mark.parametrize("route", ["A", "C"])
def test_the_configured_route_is_active_from_the_start(route: str) -> None:
    config = parse_config({**SIM_CONFIG, "link": {**SIM_CONFIG["link"], "route": route}}, REPO / "configs")
    status = Runtime(config, with_viewer=False).goals.status()
    assert (status.active_route, status.next_index) == (route, 0)


def test_openapi_lists_the_control_api(served) -> None:
    paths = served.http.get("/openapi.json").json()["paths"]
    for path in ("/api/v1/state", "/api/v1/drive", "/api/v1/stop", "/api/v1/estop", "/api/v1/estop/reset",
                 "/api/v1/lease/acquire", "/api/v1/lease/release", "/api/v1/camera", "/api/v1/goals"):
        assert path in paths


# ---------------------------------------------------------------------------------- auth, link down
@pytest.fixture(scope="module")
def guarded():
    """The app as it runs beyond loopback: a token guards driving (served here on loopback)."""
    config = parse_config({**SIM_CONFIG, "server": {"host": "0.0.0.0", "token": "s3cret-token"}}, REPO / "configs")
    assert not config.server.loopback
    link = RecordingLink()
    s = Served(Runtime(config, link=link, with_viewer=False), AuthPolicy(config.server.resolved_token(), False))
    yield s, link
    s.close()


def test_token_required_beyond_loopback(guarded) -> None:
    s, _ = guarded
    good = {"Authorization": "Bearer s3cret-token"}
    assert s.http.get("/api/v1/state").status_code == 401  # watching needs it too (no server.open_viewing)
    assert s.http.get("/api/v1/state", headers=good).status_code == 200
    assert s.http.post("/api/v1/lease/acquire", json={"holder": "x"}).status_code == 401
    bad = {"Authorization": "Bearer wrong"}
    assert s.http.post("/api/v1/lease/acquire", json={"holder": "x"}, headers=bad).status_code == 401
    assert s.http.post("/api/v1/estop").status_code == 200  # e-stop is always allowed
    assert s.http.post("/api/v1/estop/reset").status_code == 401
    assert s.http.post("/api/v1/localise/reset").status_code == 401
    assert s.http.get("/api/v1/state", headers=good).json()["estop"]
    assert s.http.post("/api/v1/estop/reset", headers=good).status_code == 200
    r = s.http.post("/api/v1/lease/acquire", json={"holder": "x"}, headers=good)
    assert r.status_code == 200
    lease_id = r.json()["lease_id"]
    body = {"lease_id": lease_id, "linear_mps": 0.01, "angular_rps": 0.0}
    assert s.http.post("/api/v1/drive", json=body).status_code == 401
    assert s.http.post("/api/v1/drive", json=body, headers=good).status_code == 200
    s.http.post("/api/v1/lease/release", json={"lease_id": lease_id}, headers=good)


def test_websocket_without_token_can_neither_watch_nor_drive(guarded) -> None:
    """(With `server.open_viewing` it could watch: tests/test_token_mode.py.)"""
    s, _ = guarded

    async def run(query: str) -> dict:
        async with websockets.connect(s.ws_url + query) as ws:
            await ws.send(json.dumps({"type": "acquire", "holder": "ws"}))
            got: dict = {}
            while "lease" not in got and "error" not in got:
                m = json.loads(await ws.recv())
                got.setdefault(m["type"], m)
            await ws.send(json.dumps({"type": "release"}))
            return got

    got = asyncio.run(run(""))
    assert list(got) == ["error"] and "token" in got["error"]["error"]  # no telemetry came first
    got = asyncio.run(run("?token=s3cret-token"))
    assert got["lease"]["ok"]


def test_lease_release_needs_the_token_beyond_loopback(guarded) -> None:
    """A watcher without the token cannot release the driver's lease (and so cannot stop and take over)."""
    s, _ = guarded
    good = {"Authorization": "Bearer s3cret-token"}
    lease_id = s.http.post("/api/v1/lease/acquire", json={"holder": "driver"}, headers=good).json()["lease_id"]
    try:
        for headers in ({}, {"Authorization": "Bearer wrong"}):
            r = s.http.post("/api/v1/lease/release", json={"lease_id": lease_id}, headers=headers)
            assert r.status_code == 401 and "token" in r.json()["detail"]
            assert s.http.get("/api/v1/state", headers=good).json()["lease_holder"] == "driver"
        assert s.runtime.arbiter.holds_lease(lease_id)
    finally:
        assert s.http.post("/api/v1/lease/release", json={"lease_id": lease_id}, headers=good).status_code == 200
    assert s.http.get("/api/v1/state", headers=good).json()["lease_holder"] is None


def test_link_down_is_503_and_reported(guarded) -> None:
    s, link = guarded
    good = {"Authorization": "Bearer s3cret-token"}
    lease_id = s.http.post("/api/v1/lease/acquire", json={"holder": "x"}, headers=good).json()["lease_id"]
    link._set_status(LinkState.DISCONNECTED, "cable pulled")
    try:
        r = s.http.post("/api/v1/drive", json={"lease_id": lease_id, "linear_mps": 0.01, "angular_rps": 0.0},
                        headers=good)
        assert r.status_code == 503 and "disconnected" in r.json()["detail"]
        st = s.http.get("/api/v1/state", headers=good).json()
        assert st["link_state"] == "disconnected" and st["link_detail"] == "cable pulled"
    finally:
        link._set_status(LinkState.CONNECTED, reconnected=True)
        s.http.post("/api/v1/lease/release", json={"lease_id": lease_id}, headers=good)


def test_refuses_to_serve_beyond_loopback_without_token(monkeypatch, capsys) -> None:
    import argparse

    from server.cli import serve

    monkeypatch.delenv("RF_TOKEN", raising=False)
    with pytest.raises(ValueError, match="token"):
        AuthPolicy(None, loopback=False)
    args = argparse.Namespace(config=str(REPO / "configs" / "sim_maze.yaml"), host="0.0.0.0", port=None,
                              viser_port=None)
    assert serve(args) == 2
    assert "token" in capsys.readouterr().err
    assert "hunter2" not in repr(AuthPolicy("hunter2", loopback=False))


def test_config_errors_name_the_field(tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {type: sim}\nteleop: {max_linear_mps: 3.0}\n")
    with pytest.raises(ConfigError, match=r"teleop\.max_linear_mps"):
        load_config(bad)
    bad.write_text("link: {type: warp}\n")
    with pytest.raises(ConfigError, match="link"):
        load_config(bad)
    bad.write_text("link: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    ok = tmp_path / "ok.yaml"
    ok.write_text("link: {type: sim}\nscene: {path: splats/x.ply}\n")
    assert load_config(ok).scene.path == tmp_path / "splats" / "x.ply"


def test_default_config_loads() -> None:
    config = load_config(REPO / "configs" / "sim_maze.yaml")
    assert config.link.type == "sim" and config.server.loopback and config.server.port == 8000
    assert config.teleop.max_linear_mps == 0.05 and config.teleop.max_angular_rps == 0.5


def test_console_page_and_viewer_client_are_served(served) -> None:
    page = served.http.get("/")
    assert page.status_code == 200 and "E-STOP" in page.text and "/static/console.js" in page.text
    assert served.http.get("/static/console.js").status_code == 200
    assert served.http.get("/static/console.css").status_code == 200
    viewer = served.http.get("/viewer/")  # served.url is http://127.0.0.1:PORT
    assert "<html" in viewer.text.lower() and '<script src="/static/view_governor.js">' in viewer.text
    port = served.url.rsplit(":", 1)[1]
    assert f"frame-ancestors 'self' http://localhost:{port}" in viewer.headers["content-security-policy"]
    assert served.http.get("/static/view_governor.js").status_code == 200
    assert served.http.get("/static/teleop_worker.js").status_code == 200
    cfg = served.http.get("/api/v1/config/console").json()
    assert cfg["token_required"] is False and cfg["max_linear_mps"] == 0.05


def test_link_events_reach_the_state(served) -> None:
    from rf.links.base import LinkEvent

    served.runtime.link.events.publish(LinkEvent(time.time(), "collision", "bumper: west wall"))
    events = state(served)["link_events"]
    assert events and events[-1]["kind"] == "collision" and events[-1]["message"] == "bumper: west wall"


def test_transit_delay_learns_the_offset_and_flags_late_messages() -> None:
    from server.routes.teleop_ws import TransitDelay

    transit = TransitDelay()
    base_ms = 5_000_000.0  # the client's clock: unrelated to the server's
    delays = [transit.delay_ms(base_ms + 20.0 * i, 100.0 + 0.020 * i + 0.004 * (i % 3)) for i in range(50)]
    assert max(delays) < 10.0  # jitter of a few ms is not lateness
    # A message sent 1 s ago (held up in a stalled link) arriving now.
    assert transit.delay_ms(base_ms + 20.0 * 50 - 1000.0, 100.0 + 0.020 * 50) == pytest.approx(1000.0, abs=10.0)
    # The minimum creeps up by exactly 1 ms per second of the server's clock.
    creeping = TransitDelay()
    creeping.delay_ms(0.0, 0.0)
    assert creeping.delay_ms(1000.0 * 1e3 - 2000.0, 1000.0) == pytest.approx(1000.0, abs=0.01)
    # A client clock running 0.05 % slow never turns fresh messages late (the minimum creeps up).
    slow = TransitDelay()
    assert max(slow.delay_ms(i * 20.0 * 0.9995, i * 0.020) for i in range(20_000)) < 5.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_transit_delay_refuses_non_finite_stamps_and_keeps_checking(bad: float) -> None:
    """A NaN minimum would make every later delay NaN, and `NaN > limit` is never true."""
    from server.routes.teleop_ws import TransitDelay

    for warmed in (False, True):  # as the connection's first stamp, and after some good ones
        transit = TransitDelay()
        if warmed:
            assert transit.delay_ms(1000.0, 10.0) == 0.0
        with pytest.raises(ValueError, match="client_time_ms must be a finite"):
            transit.delay_ms(bad, 10.02)
        assert transit.delay_ms(1040.0, 10.04) == pytest.approx(0.0, abs=1e-6)
        assert transit.delay_ms(1060.0 - 1000.0, 10.06) == pytest.approx(1000.0, abs=0.1)  # still flagged late


def test_release_with_a_wrong_lease_id_is_409_and_changes_nothing(served, lease) -> None:
    arbiter = served.runtime.arbiter
    r = served.http.post("/api/v1/drive", json={"lease_id": lease, "linear_mps": 0.05, "angular_rps": 0.0,
                                                "lifetime_s": 0.5})
    assert r.status_code == 200
    wait_for(lambda: arbiter.state().command.linear_mps > 0, 2.0, "the robot to move")
    r = served.http.post("/api/v1/lease/release", json={"lease_id": "a-watcher-guess"})
    assert r.status_code == 409 and "does not hold" in r.json()["detail"]
    st = state(served)
    assert st["lease_holder"] == "pytest" and st["commanded_linear_mps"] > 0  # the driver was not stopped
    assert served.http.post("/api/v1/lease/acquire", json={"holder": "watcher"}).status_code == 409


def test_a_joystick_burst_delayed_in_transit_does_not_drive(served, lease) -> None:
    arbiter = served.runtime.arbiter

    async def run() -> list[dict]:
        acks = []
        async with websockets.connect(served.ws_url) as ws:
            await ws.send(json.dumps({"type": "acquire", "holder": "pytest"}))
            now_ms = time.perf_counter() * 1e3
            for seq, sent_ms in enumerate([now_ms, now_ms - 1500.0]):  # the second sat 1.5 s in a queue
                await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": sent_ms, "linear": 1.0,
                                          "angular": 0.0, "deadman": True}))
            while len(acks) < 2:
                m = json.loads(await ws.recv())
                if m.get("type") == "ack":
                    acks.append(m)
            await ws.send(json.dumps({"type": "release"}))
        return acks

    served.http.post("/api/v1/lease/release", json={"lease_id": lease})
    taken: list = []
    unsubscribe = arbiter.targets.subscribe(taken.append)
    try:
        acks = asyncio.run(run())
    finally:
        unsubscribe()
    assert acks[0]["ok"] is True and acks[1]["ok"] is False and "late" in acks[1]["error"], acks
    assert [t.seq for t in taken] == [0]  # the late one never became the arbiter's target
    wait_for(lambda: arbiter.state().command.is_zero, 2.0, "the robot to be stopped")


def test_state_stream_is_shared_but_lease_flag_is_per_console(served) -> None:
    """Consoles share one snapshot per tick; `you_hold_lease` is still each console's own."""
    served.http.post("/api/v1/estop/reset")

    async def two_consoles() -> tuple[dict, dict]:
        async with websockets.connect(served.ws_url) as driver, websockets.connect(served.ws_url) as watcher:
            await driver.send(json.dumps({"type": "acquire", "holder": "ws-driver"}))

            async def held_state(ws) -> dict:
                while True:
                    m = json.loads(await ws.recv())
                    if m["type"] == "state" and m["lease_holder"] == "ws-driver":
                        return m

            mine, theirs = await asyncio.wait_for(asyncio.gather(held_state(driver), held_state(watcher)), 10)
            await driver.send(json.dumps({"type": "release"}))
            return mine, theirs

    mine, theirs = asyncio.run(two_consoles())
    assert mine["you_hold_lease"] is True
    assert theirs["you_hold_lease"] is False
    assert wait_for(lambda: state(served)["lease_holder"] is None, 5, "the lease to be released")
