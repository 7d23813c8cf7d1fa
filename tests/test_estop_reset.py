"""E-stop reset is the driver's and never restarts motion (ISO 13850 / IEC 60204-1); each press of
the e-stop is kept with its sender, and the audit log credits a reset to the client that sent it.

At the arbiter (a recording link, a hand-driven clock), at the routes in process (Starlette's test
client: refusals and audit), and over real sockets against the simulator (the robot does not move).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time

import pytest
import websockets

from rf.config import parse_config
from rf.robot import EStopLatched, LeaseError, NotRearmed, TeleopArbiter, TeleopConfig
from rf.robot.arbiter import MAX_ESTOP_LATCHES
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import RecordingLink, wait_for
from test_arbiter import FakeClock, run_ticks
from test_server_api import REPO, SIM_CONFIG
from test_teleop_ws import TOKEN, Console, app_of, connect, rig  # noqa: F401 (fixtures)


# ------------------------------------------------------------------------------------------ arbiter
@pytest.fixture
def held():
    """An arbiter whose lease is held, driving, then e-stopped."""
    link = RecordingLink()
    link.start()
    clock = FakeClock()
    arbiter = TeleopArbiter(link, TeleopConfig(), clock=clock)
    lease_id = arbiter.acquire_lease("driver").lease_id
    return link, clock, arbiter, lease_id


def stream(arbiter: TeleopArbiter, clock: FakeClock, lease_id: str, linear: float, angular: float, ticks: int,
           deadman: bool = True) -> list:
    """`ticks` ticks with one joystick input before each (as a 30 Hz stream); the outputs."""
    out = []
    for _ in range(ticks):
        arbiter.set_joystick(lease_id, linear, angular, deadman=deadman)
        out.append(run_ticks(arbiter, clock, 1))
    return out


AXES = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]


@pytest.mark.parametrize("linear, angular", AXES)
def test_a_held_deadman_drives_nothing_after_a_reset_until_released_and_pressed_again(held, linear, angular) -> None:
    link, clock, arbiter, lease_id = held
    assert not stream(arbiter, clock, lease_id, linear, angular, 10)[-1].is_zero  # driving, both signs and axes
    arbiter.estop("test")
    assert arbiter.reset_estop(lease_id) is True
    for _ in range(30):  # a second of the same held input, streamed on
        with pytest.raises(NotRearmed, match="let go of the deadman"):
            arbiter.set_joystick(lease_id, linear, angular, deadman=True)
        assert run_ticks(arbiter, clock, 1).is_zero
    assert arbiter.state().needs_release and arbiter.state().reason == "needs-release"
    arbiter.set_joystick(lease_id, linear, angular, deadman=False)  # let go
    assert run_ticks(arbiter, clock, 1).is_zero and not arbiter.state().needs_release
    assert not stream(arbiter, clock, lease_id, linear, angular, 3)[-1].is_zero  # pressed again: drives


@pytest.mark.parametrize("centred", [(0.0, 0.0), (0.05, -0.05)])  # inside the 0.1 dead zone counts as centred
def test_a_centred_stick_with_the_deadman_held_also_rearms(held, centred) -> None:
    link, clock, arbiter, lease_id = held
    arbiter.estop("test")
    arbiter.reset_estop(lease_id)
    with pytest.raises(NotRearmed):
        arbiter.set_joystick(lease_id, 0.2, 0.0, deadman=True)
    arbiter.set_joystick(lease_id, *centred, deadman=True)
    assert run_ticks(arbiter, clock, 1).is_zero
    assert not stream(arbiter, clock, lease_id, 0.0, 1.0, 3)[-1].is_zero


def test_a_rest_twist_from_before_the_reset_never_resumes_and_a_fresh_one_drives(held) -> None:
    link, clock, arbiter, lease_id = held
    arbiter.set_velocity(lease_id, 0.02, 0.0, arbiter.config.max_command_lifetime_s)
    run_ticks(arbiter, clock, 1)
    arbiter.estop("test")
    arbiter.reset_estop(lease_id)
    assert all(run_ticks(arbiter, clock, 1).is_zero for _ in range(10))  # within the old command's lifetime
    arbiter.set_velocity(lease_id, 0.02, 0.0, 0.5)  # a fresh command is the deliberate act
    assert run_ticks(arbiter, clock, 1).linear_mps > 0 and not arbiter.state().needs_release


def test_while_a_lease_is_held_only_its_holder_resets(held) -> None:
    link, clock, arbiter, lease_id = held
    arbiter.estop("test")
    for presented in (None, "guessed-id", lease_id[:-1]):
        with pytest.raises(LeaseError, match="held by 'driver', not by this client"):
            arbiter.reset_estop(presented, "intruder")
        assert arbiter.state().estop and not arbiter.state().needs_release
        with pytest.raises(EStopLatched):
            arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=False)
    assert arbiter.reset_estop(lease_id, "driver") is True and not arbiter.state().estop


def test_without_a_lease_any_caller_resets_and_a_new_driver_still_must_let_go() -> None:
    link, clock = RecordingLink(), FakeClock()
    link.start()
    arbiter = TeleopArbiter(link, TeleopConfig(), clock=clock)
    arbiter.estop("test")
    assert arbiter.reset_estop(None, "anyone") is True
    assert arbiter.reset_estop(None, "anyone") is False  # not latched: nothing to reset, nothing re-armed
    lease_id = arbiter.acquire_lease("late driver").lease_id
    with pytest.raises(NotRearmed):  # its stick was held through the reset: not a deliberate press
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=False)
    assert not stream(arbiter, clock, lease_id, 1.0, 0.0, 3)[-1].is_zero


def test_a_reset_when_not_latched_does_not_interrupt_driving(held) -> None:
    link, clock, arbiter, lease_id = held
    assert arbiter.reset_estop(lease_id) is False
    assert not stream(arbiter, clock, lease_id, 1.0, 0.0, 3)[-1].is_zero


def test_every_press_is_kept_with_its_sender_and_the_first_reason_stays(held) -> None:
    link, clock, arbiter, lease_id = held
    arbiter.estop("XR e-stop: both grips", "teleop 127.0.0.1:5001 xr")
    arbiter.estop("console e-stop", "teleop 127.0.0.1:5002 console")
    arbiter.estop("console e-stop button", "rest 127.0.0.1:5003")
    state = arbiter.state()
    assert state.estop_reason == "XR e-stop: both grips"  # the one that latched it, not the last to land
    assert [(p.reason, p.sender) for p in state.estop_latches] == [
        ("XR e-stop: both grips", "teleop 127.0.0.1:5001 xr"), ("console e-stop", "teleop 127.0.0.1:5002 console"),
        ("console e-stop button", "rest 127.0.0.1:5003")]
    assert state.estop_presses == 3
    for _ in range(3 * MAX_ESTOP_LATCHES):  # a flood is counted, not stored
        arbiter.estop("flood", "rest 127.0.0.1:6000")
    state = arbiter.state()
    assert len(state.estop_latches) == MAX_ESTOP_LATCHES and state.estop_presses == 3 + 3 * MAX_ESTOP_LATCHES
    assert state.estop_reason == "XR e-stop: both grips"
    arbiter.reset_estop(lease_id)
    assert arbiter.state().estop_latches == () and arbiter.state().estop_reason == ""
    arbiter.estop("console e-stop", "teleop 127.0.0.1:5002 console")  # a new latch starts its own record
    assert arbiter.state().estop_reason == "console e-stop" and arbiter.state().estop_presses == 1


# ----------------------------------------------------------------------------- routes, in process
def audited(caplog) -> list[tuple[str, str, str | None]]:
    return [(r.audit, r.outcome.split(":")[0], r.holder) for r in caplog.records if r.name == "rf.audit"]


def test_rest_reset_needs_the_lease_id_while_a_lease_is_held(rig, caplog) -> None:  # noqa: F811
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, link = rig
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "driver"}).json()["lease_id"]
    client.post("/api/v1/estop", json={"reason": "cable"})
    for body in (None, {}, {"lease_id": "guessed"}):
        r = client.post("/api/v1/estop/reset", json=body)
        assert r.status_code == 409, r.text
        assert "held by 'driver', not by this client" in r.json()["detail"]
        assert "only the driver may reset" in r.json()["detail"]
        assert runtime.arbiter.state().estop
    assert client.post("/api/v1/estop/reset", json={"lease_id": 5}).status_code == 422
    r = client.post("/api/v1/estop/reset", json={"lease_id": lease_id})
    assert r.status_code == 200 and not runtime.arbiter.state().estop and runtime.arbiter.state().needs_release
    # Credited to the caller: the refused ones to nobody, the driver's to the driver.
    assert [a for a in audited(caplog) if a[0] == "estop.reset"] == [
        ("estop.reset", "refused", None)] * 3 + [("estop.reset", "ok", "driver")]


def test_a_reset_with_no_lease_held_is_credited_to_its_sender_not_a_holder(rig, caplog) -> None:  # noqa: F811
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, link = rig
    client.post("/api/v1/estop", json={"reason": "cable"})
    assert client.post("/api/v1/estop/reset").status_code == 200
    assert audited(caplog)[-1] == ("estop.reset", "ok", None)


def test_websocket_reset_is_the_lease_holders_and_answers_with_its_reason(rig, caplog) -> None:  # noqa: F811
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, link = rig
    with connect(client) as driver_ws, connect(client) as other_ws:
        driver, other = Console(driver_ws), Console(other_ws)
        assert driver.acquire("xr")["ok"]
        other.send({"type": "estop"})  # anyone may press it
        other.send({"type": "estop_reset"})
        refused = other.reply()
        assert refused["type"] == "estop_reset" and refused["ok"] is False
        assert "held by 'xr', not by this client" in refused["error"] and runtime.arbiter.state().estop
        driver.send({"type": "estop_reset"})
        assert driver.reply() == {"type": "estop_reset", "ok": True}
        assert not runtime.arbiter.state().estop
        ack = driver.joy(1)  # the stick still held: refused with the reason
        assert ack["ok"] is False and "let go of the deadman" in ack["error"]
        driver.send({"type": "joy", "seq": 2, "client_time_ms": time.perf_counter() * 1e3, "linear": 0.0,
                     "angular": 0.0, "deadman": False})
        assert driver.reply()["ok"] is True
        assert driver.joy(3)["ok"] is True
    resets = [a for a in audited(caplog) if a[0] == "estop.reset"]
    assert resets == [("estop.reset", "refused", None), ("estop.reset", "ok", "xr")]
    presses = [r for r in caplog.records if getattr(r, "audit", None) == "estop"]
    assert presses[0].holder is None and presses[0].lease_holder == "xr"  # pressed by the other socket


def test_websocket_reset_without_the_token_is_refused(app_of) -> None:  # noqa: F811
    app, runtime, link = app_of(guarded=True)
    from support import local_test_client

    with local_test_client(app) as client, connect(client) as ws:
        console = Console(ws)
        console.send({"type": "estop"})
        console.send({"type": "estop_reset"})
        reply = console.reply()
        assert reply["ok"] is False and "token" in reply["error"] and runtime.arbiter.state().estop
    with local_test_client(app) as client, connect(client, f"?token={TOKEN}") as ws:
        console = Console(ws)
        console.send({"type": "estop_reset"})
        assert console.reply() == {"type": "estop_reset", "ok": True}  # no lease held: any token holder


def test_the_state_keeps_each_senders_press(rig) -> None:  # noqa: F811
    client, runtime, link = rig
    with connect(client) as ws:
        client.post("/api/v1/estop", json={"reason": "XR e-stop: both grips"})
        Console(ws).send({"type": "estop"})
        Console(ws).send({"type": "ping", "seq": 1})
        assert Console(ws).reply()["type"] == "pong"  # the e-stop message was handled before
    state = client.get("/api/v1/state").json()
    assert state["estop_reason"] == "XR e-stop: both grips" and state["estop_presses"] == 2
    (rest, ws_press) = state["estop_latches"]
    assert rest["reason"] == "XR e-stop: both grips" and rest["sender"].startswith("rest ")
    assert ws_press["reason"] == "console e-stop" and ws_press["sender"].startswith("teleop ")


def test_the_openapi_spec_lists_the_409s_of_reset_and_camera(rig) -> None:  # noqa: F811
    client, runtime, link = rig
    paths = client.get("/openapi.json").json()["paths"]
    reset = paths["/api/v1/estop/reset"]["post"]
    assert "lease_id" in reset["description"] and "409" in reset["responses"]
    assert "EStopResetRequest" in str(reset["requestBody"])
    camera = paths["/api/v1/camera"]["put"]["responses"]
    assert "locks the camera" in camera["409"]["description"]
    assert camera["409"]["content"]["application/json"]["schema"]["$ref"].endswith("/ErrorBody")


# ------------------------------------------------------------------ over real sockets, simulator
@pytest.fixture(scope="module")
def served():
    s = ThreadedServer(Runtime(parse_config(SIM_CONFIG, REPO / "configs"), with_viewer=False),
                       AuthPolicy(None, loopback=True))
    yield s
    s.close()


def pose(served) -> tuple[float, float, float]:
    p = served.http.get("/api/v1/state").json()["truth_pose_world"]
    return p["x_m"], p["y_m"], p["yaw_rad"]


def at_rest(served, timeout_s: float = 5.0) -> tuple[float, float, float]:
    """The pose once the robot has stopped (the simulated Burger brakes over a few millimetres after
    an e-stop): unchanged by more than 0.1 mm over 0.3 s."""
    deadline = time.monotonic() + timeout_s
    before = pose(served)
    while True:
        time.sleep(0.3)
        now = pose(served)
        if moved(before, now) < 1e-4:
            return now
        assert time.monotonic() < deadline, "the robot did not come to rest after the e-stop"
        before = now


def moved(a, b) -> float:
    """Distance plus heading change (m + rad) between two poses."""
    return math.hypot(b[0] - a[0], b[1] - a[1]) + abs(math.remainder(b[2] - a[2], math.tau))


@pytest.mark.parametrize("linear, angular", [(1.0, 0.0), (0.0, -1.0)])
def test_websocket_reset_under_a_streaming_held_joystick_moves_nothing_until_pressed_again(served, linear,
                                                                                          angular) -> None:
    served.http.post("/api/v1/estop/reset")
    held = {"deadman": True}

    async def driver() -> dict:
        marks = {}
        async with websockets.connect(served.ws_url) as ws:
            replies: list[dict] = []

            async def read() -> None:
                async for text in ws:
                    m = json.loads(text)
                    if m["type"] != "state":
                        replies.append(m)

            async def joystick() -> None:
                seq = 0
                while True:
                    await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                              "linear": linear, "angular": angular, "deadman": held["deadman"]}))
                    seq += 1
                    await asyncio.sleep(1 / 30)

            reader = asyncio.create_task(read())
            await ws.send(json.dumps({"type": "acquire", "holder": "held-stick"}))
            marks["start"] = pose(served)
            stick = asyncio.create_task(joystick())
            await asyncio.sleep(1.0)
            marks["driving"] = pose(served)
            await asyncio.to_thread(served.http.post, "/api/v1/estop", json={"reason": "pytest"})
            await asyncio.to_thread(at_rest, served)  # stopped
            await ws.send(json.dumps({"type": "estop_reset"}))
            await asyncio.sleep(0.3)
            marks["reset"] = pose(served)
            marks["reset_reply"] = next(m for m in replies if m["type"] == "estop_reset")
            await asyncio.sleep(1.5)  # the same held stick, streaming on at 30 Hz
            marks["after_reset"] = pose(served)
            marks["refusal"] = next((m["error"] for m in replies[::-1] if m["type"] == "ack" and not m["ok"]), None)
            held["deadman"] = False  # let go ...
            await asyncio.sleep(0.3)
            held["deadman"] = True  # ... and press again
            await asyncio.sleep(1.0)
            marks["pressed_again"] = pose(served)
            stick.cancel()
            await ws.send(json.dumps({"type": "release"}))
            reader.cancel()
        return marks

    marks = asyncio.run(driver())
    assert moved(marks["start"], marks["driving"]) > 0.005  # it was driving before the e-stop
    assert marks["reset_reply"] == {"type": "estop_reset", "ok": True}
    assert moved(marks["reset"], marks["after_reset"]) < 1e-3, "the reset resumed the held stick's motion"
    assert "let go of the deadman" in marks["refusal"]
    assert moved(marks["after_reset"], marks["pressed_again"]) > 0.005, "pressing again did not drive"


def test_rest_reset_moves_nothing_until_a_fresh_command(served) -> None:
    served.http.post("/api/v1/estop/reset")
    lease_id = served.http.post("/api/v1/lease/acquire", json={"holder": "script"}).json()["lease_id"]
    try:
        command = {"lease_id": lease_id, "linear_mps": 0.05, "angular_rps": 0.0, "lifetime_s": 0.5}
        for _ in range(8):  # driving: each command holds 0.5 s
            assert served.http.post("/api/v1/drive", json=command).status_code == 200
            time.sleep(0.1)
        assert served.http.post("/api/v1/estop", json={"reason": "pytest"}).status_code == 200
        at_rest(served)
        refused = served.http.post("/api/v1/estop/reset")  # not the driver: refused, still latched
        assert refused.status_code == 409 and served.http.get("/api/v1/state").json()["estop"]
        assert served.http.post("/api/v1/estop/reset", json={"lease_id": lease_id}).status_code == 200
        at_reset = pose(served)
        time.sleep(0.6)  # past the lifetime of the last command sent before the e-stop
        assert moved(at_reset, pose(served)) < 1e-3, "a command sent before the reset resumed"
        drive = served.http.post("/api/v1/drive", json=command)  # the fresh command
        assert drive.status_code == 200, drive.text
        wait_for(lambda: moved(at_reset, pose(served)) > 0.002, 3.0, "a fresh command to drive")
    finally:
        served.http.post("/api/v1/stop")
        served.http.post("/api/v1/lease/release", json={"lease_id": lease_id})
