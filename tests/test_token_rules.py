"""Token mode, route by route, in process: every state-changing action is 401 without the token
(and changes nothing), accepted with it; stopping never needs it; the token cookie's flags.

The real app over Starlette's test client with the runtime not started (as tests/test_teleop_ws.py),
so each check is quick enough to run per mutant (`make mutate`'s routes and security groups).
tests/test_server_security.py tries the same rules against a real uvicorn server.
"""

from __future__ import annotations

import json
import pathlib

import pytest
from starlette.testclient import TestClient

from server.app import create_app
from server.auth import AuthPolicy
from study_support import study_runtime
from support import RecordingLink, wait_for

TOKEN = "s3cret-token"
WITH_TOKEN = {"Authorization": f"Bearer {TOKEN}"}


def serve(tmp_path: pathlib.Path, with_viewer: bool):
    """(client, runtime, link): a token server with a study (and, asked, its 3D view: viser on
    loopback); the rest of the runtime (arbiter thread, fusion) not started."""
    link = RecordingLink()
    with study_runtime(tmp_path, link, with_viewer) as runtime:
        app = create_app(runtime, AuthPolicy(TOKEN, loopback=False), manage_runtime=False)
        with TestClient(app, base_url="http://127.0.0.1", headers={"Content-Type": "application/json"}) as client:
            yield client, runtime, link


@pytest.fixture
def guarded(tmp_path):
    yield from serve(tmp_path, with_viewer=False)


@pytest.fixture
def guarded_with_view(tmp_path):
    yield from serve(tmp_path, with_viewer=True)


def refused_then_accepted(client, method: str, path: str, body: dict) -> None:
    without = client.request(method, path, content=json.dumps(body))
    assert without.status_code == 401, (path, without.status_code, without.text)
    assert "token" in without.json()["detail"] and without.headers["www-authenticate"] == "Bearer"
    wrong = client.request(method, path, content=json.dumps(body), headers={"Authorization": "Bearer guess"})
    assert wrong.status_code == 401, (path, wrong.status_code)


def test_lowering_the_caps_needs_the_token(guarded) -> None:
    client, runtime, _ = guarded
    before = runtime.arbiter.caps
    body = {"max_linear_mps": 0.05, "max_angular_rps": 0.5}
    refused_then_accepted(client, "PUT", "/api/v1/teleop/caps", body)
    assert runtime.arbiter.caps == before
    assert client.put("/api/v1/teleop/caps", json=body, headers=WITH_TOKEN).status_code == 200
    assert runtime.arbiter.caps == (0.05, 0.5)


def test_changing_layers_needs_the_token(guarded_with_view) -> None:
    client, runtime, _ = guarded_with_view
    assert runtime.viewer.layers["splats"] is True
    body = {"layers": {"splats": False}, "point_size_m": 0.02}
    refused_then_accepted(client, "PUT", "/api/v1/view", body)
    assert runtime.viewer.layers["splats"] is True
    assert client.get("/api/v1/state", headers=WITH_TOKEN).json()["layers"]["splats"] is True
    assert client.put("/api/v1/view", json=body, headers=WITH_TOKEN).status_code == 200
    assert runtime.viewer.layers["splats"] is False
    assert client.get("/api/v1/state", headers=WITH_TOKEN).json()["layers"]["splats"] is False


def test_starting_and_stopping_a_recording_need_the_token(guarded, tmp_path) -> None:
    client, runtime, _ = guarded
    refused_then_accepted(client, "POST", "/api/v1/recording/start", {"name": "tokentest"})
    assert runtime.recording.status() is None and not (tmp_path / "recordings" / "tokentest.mcap").exists()
    r = client.post("/api/v1/recording/start", json={"name": "tokentest"}, headers=WITH_TOKEN)
    assert r.status_code == 200 and r.json()["recording"] is True
    refused_then_accepted(client, "POST", "/api/v1/recording/stop", {})
    assert runtime.recording.status() is not None  # still recording
    r = client.post("/api/v1/recording/stop", json={}, headers=WITH_TOKEN)
    assert r.status_code == 200 and r.json()["path"].endswith("tokentest.mcap")
    assert runtime.recording.status() is None


def test_aborting_a_trial_needs_the_token(guarded) -> None:
    client, runtime, _ = guarded
    refused_then_accepted(client, "POST", "/api/v1/study/participant", {"participant": 1})
    assert runtime.study.phase == "idle"
    assert client.post("/api/v1/study/participant", json={"participant": 1}, headers=WITH_TOKEN).status_code == 200
    refused_then_accepted(client, "POST", "/api/v1/study/start", {})
    assert runtime.study.phase == "ready"
    assert client.post("/api/v1/study/start", json={}, headers=WITH_TOKEN).status_code == 200
    assert runtime.study.phase == "running"
    refused_then_accepted(client, "POST", "/api/v1/study/abort", {"reason": "pytest"})
    assert runtime.study.phase == "running"
    r = client.post("/api/v1/study/abort", json={"reason": "pytest"}, headers=WITH_TOKEN)
    assert r.status_code == 200 and r.json()["phase"] == "ready" and r.json()["last_result"]["status"] == "aborted"


def test_other_state_changes_need_the_token(guarded) -> None:
    """The remaining state-changing REST routes: refused without the token, whatever the body."""
    client, runtime, _ = guarded
    route_before = runtime.goals.status().active_route
    for method, path, body in (
        ("POST", "/api/v1/drive", {"lease_id": "x", "linear_mps": 0.0, "angular_rps": 0.0}),
        ("POST", "/api/v1/estop/reset", {}),
        ("POST", "/api/v1/localise/reset", {}),
        ("POST", "/api/v1/lease/acquire", {"holder": "x"}),
        ("POST", "/api/v1/lease/release", {"lease_id": "x"}),
        ("PUT", "/api/v1/camera", {"mode": "follow", "console_tag": "abcdefgh12"}),
        ("PUT", "/api/v1/view/stream", {"console_tag": "abcdefgh12", "max_mbps": 1.0}),
        ("PUT", "/api/v1/view/splats", {"console_tag": "abcdefgh12", "detail": "preview"}),
        ("POST", "/api/v1/goals", {"route": None}),
    ):
        refused_then_accepted(client, method, path, body)
    assert runtime.arbiter.lease_holder is None and runtime.goals.status().active_route == route_before


def test_stop_and_estop_need_no_token(guarded) -> None:
    client, runtime, _ = guarded
    assert client.post("/api/v1/stop", json={}).status_code == 200
    assert client.post("/api/v1/estop", json={"reason": "pytest"}).status_code == 200
    assert runtime.arbiter.state().estop


def test_websocket_estop_needs_no_token_in_token_mode(guarded) -> None:
    """Stopping is never refused: a socket without the token latches the e-stop (and may not drive)."""
    client, runtime, _ = guarded
    assert not runtime.arbiter.state().estop
    with client.websocket_connect("ws://127.0.0.1/api/v1/teleop") as ws:
        ws.send_text(json.dumps({"type": "acquire", "holder": "no-token"}))
        while (reply := ws.receive_json())["type"] == "state":
            pass
        assert "token" in reply.get("error", ""), reply  # driving is refused ...
        ws.send_text(json.dumps({"type": "estop"}))
        wait_for(lambda: runtime.arbiter.state().estop, what="the e-stop to latch")  # ... stopping is not
    assert runtime.arbiter.state().estop_reason == "console e-stop"


@pytest.mark.parametrize("scheme, secure", [("https", True), ("http", False)])
def test_token_cookie_is_httponly_strict_and_secure_under_tls(guarded, scheme: str, secure: bool) -> None:
    client, _, _ = guarded
    r = client.get(f"{scheme}://127.0.0.1/?token={TOKEN}", follow_redirects=False)
    assert r.status_code == 303
    flags = [f.strip().lower() for f in r.headers["set-cookie"].split(";")]
    assert flags[0] == f"rf_token={TOKEN}".lower()
    assert "httponly" in flags and "samesite=strict" in flags
    assert ("secure" in flags) is secure


def test_every_state_changing_route_declares_the_token(guarded) -> None:
    """Each route that changes state carries `require_token` itself (the gate in front backs it up,
    tests/test_auth_unit.py tries it alone), so OpenAPI and Swagger show it needs the token;
    stopping alone does not."""
    client, _, _ = guarded
    doc = client.get("/openapi.json", headers=WITH_TOKEN).json()
    operations = {(method.upper(), path): op for path, ops in doc["paths"].items() for method, op in ops.items()}
    changing = {k for k in operations if k[0] in {"POST", "PUT", "PATCH", "DELETE"}}
    assert {("PUT", "/api/v1/teleop/caps"), ("POST", "/api/v1/recording/start"), ("POST", "/api/v1/study/abort"),
            ("PUT", "/api/v1/view")} <= changing
    # Stopping is open, the default robot's and each robot's of a fleet (/api/v1/robots/{robot}/...).
    stopping = {(m, prefix + action) for m in ("POST",) for action in ("stop", "estop")
                for prefix in ("/api/v1/", "/api/v1/robots/{robot}/")}
    assert stopping <= changing
    for key in changing - stopping:
        assert operations[key].get("security") == [{"HTTPBearer": []}], key
    for key in stopping:
        assert "security" not in operations[key], key
