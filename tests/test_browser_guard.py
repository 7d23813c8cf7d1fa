"""The browser guard's REST refusals, in process (quick enough to run per mutant; the same attacks
against a real uvicorn server are tests/test_server_security.py's): each refusal is a JSON
`{"detail": ...}` with its status, and nothing reaches the route."""

from __future__ import annotations

import pathlib

import pytest
from starlette.testclient import TestClient

from rf.config import parse_config
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from support import RecordingLink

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
            400, "server.allowed_hosts")
    refused(client.post("/api/v1/lease/acquire", content=body, headers={**json_type, "Origin": "http://evil.example"}),
            403, "may not control this server")
    refused(client.post("/api/v1/lease/acquire", content=body, headers={"Content-Type": "text/plain"}),
            415, "application/json")
    assert runtime.arbiter.lease_holder is None
    assert client.post("/api/v1/lease/acquire", content=body, headers=json_type).status_code == 200  # the console's own
    r = client.post("/api/v1/estop", content="x", headers={"Content-Type": "text/plain", "Origin": "http://evil.example"})
    assert r.status_code == 200 and runtime.arbiter.state().estop  # stopping is never refused
