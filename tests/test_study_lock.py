"""The study's condition lock on every server surface, route by route, and whose actions and
e-stops count: a served simulator with a study loaded, P01's first trial (C1: live points only,
free camera) ready or running."""

from __future__ import annotations

import csv
import pathlib

import pytest
import yaml

from rf.config import parse_config
from rf.study.design import load_study
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.study import StudyRunner
from server.threaded import ThreadedServer, free_port
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    out = tmp_path_factory.mktemp("lock")
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    data["results_dir"] = str(out / "results")
    (out / "study.yaml").write_text(yaml.safe_dump(data))
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
        "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "scene": {"enabled": False},
        "teleop": {"max_linear_mps": 0.22, "max_angular_rps": 2.0, "lease_timeout_s": 60.0},
        "server": {"viser_port": free_port()},
    }, REPO / "configs")
    runtime = Runtime(config, with_viewer=True)
    runtime.study = StudyRunner(runtime, load_study(out / "study.yaml"))
    server = ThreadedServer(runtime, AuthPolicy(None, loopback=True), start_timeout_s=120)
    wait_for(lambda: runtime.link.connected, what="sim link")
    yield server
    server.close()


@pytest.fixture
def ready(served):
    """P01's first trial ready, its condition locked; the lease id of the driver."""
    http = served.http
    lease_id = http.post("/api/v1/lease/acquire", json={"holder": "P01"}).json()["lease_id"]
    r = http.post("/api/v1/study/participant", json={"participant": 1, "lease_id": lease_id})
    assert r.status_code == 200 and r.json()["phase"] == "ready", r.text
    yield lease_id
    if http.get("/api/v1/study").json()["phase"] == "running":
        http.post("/api/v1/study/abort", json={"reason": "test over", "lease_id": lease_id})
    http.post("/api/v1/lease/release", json={"lease_id": lease_id})


def refused_events(served) -> list[str]:
    return [e.message for e in list(served.runtime.events) if e.kind == "study_refused"]


CHANGES = {  # each surface's change of C1's condition, and a request the condition allows
    "layers": (("put", "/api/v1/view", {"layers": {"splats": True}}), ("put", "/api/v1/view", {"layers": {"splats": False}})),
    "caps": (("put", "/api/v1/teleop/caps", {"max_linear_mps": 0.1, "max_angular_rps": 1.0}), None),
    "route": (("post", "/api/v1/goals", {"route": "B"}), None),
    "camera": (("put", "/api/v1/camera", {"mode": "follow", "console_tag": "no-such-view"}),
               ("put", "/api/v1/camera", {"mode": "free", "console_tag": "no-such-view"})),
    "xr_mode": (("put", "/api/v1/xr/mode", {"mode": "follow"}), ("put", "/api/v1/xr/mode", {"mode": "free"})),
}


@pytest.mark.parametrize("surface", list(CHANGES))
def test_a_change_to_the_condition_is_refused_with_the_reason_and_logged(served, ready, surface):
    http = served.http
    change, allowed = CHANGES[surface]
    before = len(refused_events(served))
    r = getattr(http, change[0])(change[1], json=change[2])
    assert r.status_code == 409, r.text
    assert "P01 trial 1 (C1 on route A) is ready" in r.json()["detail"]
    assert len(refused_events(served)) == before + 1 and r.json()["detail"] in refused_events(served)[-1]
    if allowed is not None:  # what the condition itself says passes (404: no such view, not locked)
        assert getattr(http, allowed[0])(allowed[1], json=allowed[2]).status_code in (200, 404)
    state = http.get("/api/v1/state").json()
    assert state["layers"]["splats"] is False and state["camera_lock"] == "free"
    assert (state["max_linear_mps"], state["max_angular_rps"]) == (0.05, 0.5)
    assert state["study"]["lock_reason"] and state["study"]["phase"] == "ready"


@pytest.mark.parametrize("surface", list(CHANGES))
def test_without_a_trial_the_same_change_is_taken(served, surface):
    http = served.http
    runner = served.runtime.study
    runner.phase = "done"  # no trial ready or running: nothing locked
    try:
        change, _ = CHANGES[surface]
        r = getattr(http, change[0])(change[1], json=change[2])
        assert r.status_code in (200, 404), r.text  # (camera: no such view, but not locked)
        assert http.get("/api/v1/state").json()["camera_lock"] is None
    finally:
        http.put("/api/v1/view", json={"layers": {"splats": False}})


@pytest.mark.parametrize("action,body", [("participant", {"participant": 1}), ("start", {}),
                                         ("abort", {"reason": "x"}), ("redo", {"participant": 1, "position": 1})])
def test_study_actions_are_the_drivers(served, ready, action, body):
    http = served.http
    r = http.post(f"/api/v1/study/{action}", json=body)
    assert r.status_code == 409 and "P01 holds the drive lease and study actions are the driver's" in r.json()["detail"]
    r = http.post(f"/api/v1/study/{action}", json={**body, "lease_id": "not-the-lease"})
    assert r.status_code == 409
    assert refused_events(served)[-1].startswith(f"study {action} refused")


def test_only_the_drivers_e_stops_count_and_drive_bys_are_logged(served, ready):
    http = served.http
    assert http.post("/api/v1/study/start", json={"lease_id": ready}).status_code == 200
    assert http.post("/api/v1/estop", json={"reason": "participant", "lease_id": ready}).status_code == 200
    http.post("/api/v1/estop/reset", json={})
    assert http.post("/api/v1/estop", json={"reason": "someone else"}).status_code == 200  # no lease id
    http.post("/api/v1/estop/reset", json={})
    wait_for(lambda: any(e.kind == "estop_driveby" for e in list(served.runtime.events)), what="the drive-by event")
    assert http.post("/api/v1/study/abort", json={"reason": "e-stop test", "lease_id": ready}).status_code == 200
    row = list(csv.DictReader(open(served.runtime.study.results_path)))[-1]
    assert (row["estops"], row["estops_driveby"], row["status"]) == ("1", "1", "aborted")
