"""The REST routes' own logic, in process: what each one changes, the status and words of each
refusal, and the audit record each call leaves (the real app over Starlette's test client, the
runtime not started: a recording link shows what the arbiter was made to send).

Quick enough to run per mutant (`make mutate`'s routes group). tests/test_server_api.py and
tests/test_audit.py drive the same routes over a real socket against the simulator.
"""

from __future__ import annotations

import logging
import pathlib

import numpy as np
import pytest
import viser.transforms as vtf

from rf.config import parse_config
from rf.links.base import LinkState
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from support import RecordingLink, local_test_client

REPO = pathlib.Path(__file__).resolve().parent.parent
MAX_LINEAR_MPS, MAX_ANGULAR_RPS = 0.22, 2.0


class RouteLink(RecordingLink):
    """A recording link that also keeps the routes the simulator was told to time."""

    def __init__(self) -> None:
        super().__init__()
        self.routes: list[str] = []

    def select_route(self, route: str) -> None:
        self.routes.append(route)


@pytest.fixture
def rig(tmp_path):
    link = RouteLink()
    link.start()
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
        "scene": {"enabled": False},
        "teleop": {"max_linear_mps": MAX_LINEAR_MPS, "max_angular_rps": MAX_ANGULAR_RPS},
        "record": {"dir": str(tmp_path / "recordings")},
    }, REPO / "configs")
    runtime = Runtime(config, link=link, with_viewer=False)
    events = []
    runtime.arbiter.events.subscribe(events.append)
    with local_test_client(create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False)) as client:
        yield client, runtime, link, events
    runtime.recording.stop()
    runtime.arbiter.close()


def audited(caplog) -> list[tuple[str, str, str | None]]:
    return [(r.audit, r.outcome.split(":")[0], r.holder) for r in caplog.records if hasattr(r, "audit")]


def refused(r, status: int, detail: str) -> None:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.json()["detail"] == detail, r.json()


def test_lease_and_drive_routes_change_what_they_say_and_refuse_with_the_reason(rig, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, link, _ = rig
    arbiter = runtime.arbiter
    r = client.post("/api/v1/lease/acquire", json={"holder": "desk"})
    assert r.status_code == 200
    lease = r.json()
    assert lease["holder"] == "desk" and lease["timeout_s"] == arbiter.config.lease_timeout_s and lease["lease_id"]
    assert arbiter.lease_holder == "desk" and arbiter.holds_lease(lease["lease_id"])
    other = client.post("/api/v1/lease/acquire", json={"holder": "intruder"})
    assert other.status_code == 409 and "desk" in other.json()["detail"], other.text
    taken = []
    arbiter.targets.subscribe(taken.append)
    twist = {"lease_id": lease["lease_id"], "linear_mps": 0.1, "angular_rps": -0.5, "lifetime_s": 0.25}
    assert client.post("/api/v1/drive", json=twist).json() == {"ok": True, "detail": ""}
    assert len(taken) == 1 and (taken[0].linear_mps, taken[0].angular_rps, taken[0].deadman) == (0.1, -0.5, True)
    beyond = client.post("/api/v1/drive", json={**twist, "angular_rps": -MAX_ANGULAR_RPS - 0.1})
    assert beyond.status_code == 422 and "angular_rps" in beyond.json()["detail"], beyond.text  # refused, not clamped
    forged = client.post("/api/v1/drive", json={**twist, "lease_id": "forged"})
    assert forged.status_code == 409, forged.text
    assert len(taken) == 1  # neither refusal was taken
    wrong = client.post("/api/v1/lease/release", json={"lease_id": "forged"})
    refused(wrong, 409, "this lease id does not hold the drive lease")
    assert arbiter.lease_holder == "desk"
    sent_before = len(link.sent)
    assert client.post("/api/v1/lease/release", json={"lease_id": lease["lease_id"]}).json() == {
        "ok": True, "detail": "lease released; robot stopped"}
    assert arbiter.lease_holder is None and len(link.sent) > sent_before and link.sent[-1].is_zero
    anonymous = client.post("/api/v1/lease/acquire")  # no body: the default holder
    assert anonymous.status_code == 200 and anonymous.json()["holder"] == "operator"
    assert audited(caplog) == [
        ("lease.acquire", "ok", "desk"), ("lease.acquire", "refused", "intruder"), ("drive", "ok", "desk"),
        ("drive", "refused", "desk"), ("drive", "refused", "desk"), ("lease.release", "refused", "desk"),
        ("lease.release", "ok", "desk"), ("lease.acquire", "ok", "operator"),
    ]
    drive = next(r for r in caplog.records if getattr(r, "audit", None) == "drive")
    assert (drive.linear_mps, drive.angular_rps, drive.lifetime_s, drive.client) == (0.1, -0.5, 0.25, "testclient:50000")
    refusal = [r for r in caplog.records if getattr(r, "audit", None) == "drive"][1]
    assert refusal.outcome.startswith("refused: ") and "angular_rps" in refusal.outcome
    assert (refusal.linear_mps, refusal.angular_rps) == (0.1, -MAX_ANGULAR_RPS - 0.1)  # what was asked, refused


def test_a_drive_is_refused_with_409_while_the_e_stop_is_latched_and_503_while_the_link_is_down(rig) -> None:
    client, runtime, link, _ = rig
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "desk"}).json()["lease_id"]
    twist = {"lease_id": lease_id, "linear_mps": 0.1, "angular_rps": 0.0}
    runtime.arbiter.estop("pytest")
    latched = client.post("/api/v1/drive", json=twist)
    assert latched.status_code == 409 and "e-stop is latched" in latched.json()["detail"], latched.text
    runtime.arbiter.reset_estop(lease_id)
    link._set_status(LinkState.DISCONNECTED, "cable out")
    down = client.post("/api/v1/drive", json=twist)
    assert down.status_code == 503 and "cable out" in down.json()["detail"], down.text


def test_caps_are_lowered_within_the_configured_ones_and_audited(rig, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, _, _ = rig
    assert client.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.1, "max_angular_rps": 1.0}).json() == {
        "ok": True, "detail": ""}
    assert runtime.arbiter.caps == (0.1, 1.0)
    above = client.put("/api/v1/teleop/caps", json={"max_linear_mps": MAX_LINEAR_MPS + 0.01, "max_angular_rps": 1.0})
    assert above.status_code == 422 and "max_linear_mps" in above.json()["detail"], above.text
    assert runtime.arbiter.caps == (0.1, 1.0)
    assert audited(caplog) == [("caps", "ok", None), ("caps", "refused", None)]
    caps = next(r for r in caplog.records if getattr(r, "audit", None) == "caps")
    assert (caps.max_linear_mps, caps.max_angular_rps) == (0.1, 1.0)


def test_stop_zeroes_and_estop_latches_with_its_reason_and_who_pressed_it(rig, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, link, events = rig
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "desk"}).json()["lease_id"]
    sent_before = len(link.sent)
    assert client.post("/api/v1/stop").json() == {"ok": True, "detail": ""}
    assert len(link.sent) == sent_before + 1 and link.sent[-1].is_zero
    for body, reason, by_driver in (
        ({"reason": "cable", "lease_id": lease_id}, "cable", True),  # the driver's own press
        ({"reason": "x" * 300, "lease_id": "forged"}, "x" * 200, False),  # a long reason is cut; not the driver
        ({"reason": ""}, "operator", False),
        ("not json at all", "operator", False),  # any body at all latches
        ({"reason": "r", "lease_id": 7}, "r", False),
    ):
        runtime.arbiter.reset_estop(lease_id)
        kwargs = {"json": body} if isinstance(body, dict) else {"content": body}
        r = client.post("/api/v1/estop", **kwargs)
        assert r.json() == {"ok": True, "detail": "e-stop latched"}, r.text
        state = runtime.arbiter.state()
        assert state.estop and state.estop_reason == reason, (body, state.estop_reason)
        assert state.estop_latches[0].sender == "rest testclient:50000"
        press = [e for e in events if e.kind == "estop"][-1]
        assert press.data["by_driver"] is by_driver, body
    assert client.post("/api/v1/estop").json()["detail"] == "e-stop latched"  # no body at all
    assert audited(caplog)[1:3] == [("stop", "ok", "desk"), ("estop", "ok", None)]  # a press credited to no lease
    press = next(r for r in caplog.records if getattr(r, "audit", None) == "estop")
    assert (press.reason, press.lease_holder, press.by_driver) == ("cable", "desk", True)


def test_the_e_stop_reset_is_the_drivers_and_says_what_it_did(rig, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, _, _ = rig
    assert client.post("/api/v1/estop/reset").json() == {"ok": True, "detail": "e-stop was not latched"}
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "desk"}).json()["lease_id"]
    runtime.arbiter.estop("pytest")
    for body in ({}, {"lease_id": "forged"}):
        r = client.post("/api/v1/estop/reset", json=body)
        assert r.status_code == 409, r.text
        assert r.json()["detail"].endswith(": only the driver may reset the e-stop (send the lease_id from lease/acquire)")
        assert runtime.arbiter.state().estop
    r = client.post("/api/v1/estop/reset", json={"lease_id": lease_id})
    assert r.json() == {"ok": True, "detail": "e-stop reset; nothing moves until a fresh command"}
    assert not runtime.arbiter.state().estop
    assert audited(caplog) == [("estop.reset", "ok", None), ("lease.acquire", "ok", "desk"),
                               ("estop.reset", "refused", None), ("estop.reset", "refused", None),
                               ("estop.reset", "ok", "desk")]


def test_localise_reset_puts_the_correction_back_to_the_start(rig) -> None:
    client, runtime, _, _ = rig
    start = runtime.localiser.T_world_odom().as_matrix()
    runtime.localiser.reset(vtf.SE3.from_translation(np.array([1.0, 2.0, 0.0])))
    assert not np.allclose(runtime.localiser.T_world_odom().as_matrix(), start)
    r = client.post("/api/v1/localise/reset")
    assert r.json() == {"ok": True, "detail": "localisation reset to the start pose"}
    assert np.allclose(runtime.localiser.T_world_odom().as_matrix(), start)


def test_the_3d_view_routes_say_when_there_is_no_view(rig) -> None:
    client, _, _, _ = rig
    detail = "this server runs without the 3D view"
    refused(client.put("/api/v1/camera", json={"mode": "follow", "console_tag": "abcdefgh12"}), 503, detail)
    refused(client.put("/api/v1/view", json={"layers": {"splats": False}}), 503, detail)
    refused(client.put("/api/v1/view/stream", json={"console_tag": "abcdefgh12", "max_mbps": 1.0}), 503, detail)
    refused(client.put("/api/v1/view/splats", json={"console_tag": "abcdefgh12", "detail": "preview"}), 503, detail)
    refused(client.get("/api/v1/view/stream", params={"console_tag": "abcdefgh12"}), 503, detail)
    assert client.put("/api/v1/xr/mode", json={"mode": "follow"}).json() == {"ok": True, "detail": "follow view"}


def test_goals_show_a_route_from_its_first_and_the_simulator_times_it(rig) -> None:
    client, runtime, link, _ = rig
    listed = client.get("/api/v1/goals").json()
    route = next(name for name in listed["routes"] if name != listed["active_route"])
    r = client.post("/api/v1/goals", json={"route": route})
    assert r.status_code == 200 and r.json()["active_route"] == route and r.json()["next_index"] == 0
    assert link.routes == [route] and runtime.goals.status().active_route == route
    unknown = client.post("/api/v1/goals", json={"route": "no-such-route"})
    assert unknown.status_code == 422 and "no-such-route" in unknown.json()["detail"], unknown.text
    assert runtime.goals.status().active_route == route
    cleared = client.post("/api/v1/goals", json={"route": None})
    assert cleared.status_code == 200 and cleared.json()["active_route"] is None
    assert link.routes == [route]  # clearing times nothing
    assert client.get("/api/v1/goals").json()["active_route"] is None


def test_state_and_session_read_the_runtime(rig) -> None:
    client, runtime, _, _ = rig
    runtime.arbiter.estop("pytest")
    state = client.get("/api/v1/state").json()
    assert state["estop"] is True and state["estop_reason"] == "pytest"
    session = client.get("/api/v1/session").json()
    assert session == {"recording": session["recording"], "replay": None, "study": None}
    assert session["recording"]["recording"] is False
    assert client.post("/api/v1/recording/start", json={"name": "session"}).status_code == 200
    assert client.get("/api/v1/session").json()["recording"]["recording"] is True
    refused(client.get("/api/v1/study"), 409, "no study is loaded (rf serve --study STUDY.yaml)")
    refused(client.post("/api/v1/study/participant", json={"participant": 1}), 409,
            "no study is loaded (rf serve --study STUDY.yaml)")


@pytest.fixture
def study_rig(tmp_path, rig):
    from rf.study.design import load_study
    from server.study import StudyRunner
    from study_support import study_file

    client, runtime, link, events = rig
    runtime.study = StudyRunner(runtime, load_study(study_file(tmp_path)))
    yield client, runtime


def test_study_actions_are_the_drivers_while_a_lease_is_held(study_rig) -> None:
    client, runtime = study_rig
    assert client.get("/api/v1/study").json()["phase"] == "idle"
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "desk"}).json()["lease_id"]
    for path, action, body in (("participant", "participant", {"participant": 1}), ("start", "start", {}),
                               ("abort", "abort", {"reason": "pytest"}), ("redo", "redo", {"participant": 1, "position": 1})):
        for lease in (None, "forged"):
            r = client.post(f"/api/v1/study/{path}", json={**body, **({"lease_id": lease} if lease else {})})
            refused(r, 409, f"study {action} refused: desk holds the drive lease and study actions are the driver's "
                            "(send its lease_id)")
    assert runtime.study.phase == "idle"
    refusal = [e for e in runtime.events if e.kind == "study_refused"][-1]
    assert refusal.data == {"what": "study.redo", "by": "testclient:50000"}
    r = client.post("/api/v1/study/participant", json={"participant": 1, "lease_id": lease_id})
    assert r.status_code == 200 and r.json()["phase"] == "ready" and r.json()["participant"] == 1
    r = client.post("/api/v1/study/start", json={"lease_id": lease_id, "practice": True})
    assert r.status_code == 200 and r.json()["phase"] == "running" and r.json()["practice"] is True
    r = client.post("/api/v1/study/start", json={"lease_id": lease_id})  # a trial is running already
    assert r.status_code == 409 and r.json()["detail"], r.text
    r = client.post("/api/v1/study/abort", json={"lease_id": lease_id, "reason": "pytest"})
    assert r.status_code == 200 and r.json()["last_result"]["status"] == "aborted"
    r = client.post("/api/v1/study/redo", json={"lease_id": lease_id, "participant": 1, "position": 2})
    assert r.status_code == 200 and r.json()["phase"] == "ready", r.text
    bad = client.post("/api/v1/study/redo", json={"lease_id": lease_id, "participant": 1, "position": 99})
    assert bad.status_code == 409 and "position must be 1.." in bad.json()["detail"], bad.text
    assert client.get("/api/v1/session").json()["study"]["phase"] == "ready"


def test_recording_routes_refuse_twice_with_the_reason(rig, tmp_path) -> None:
    client, runtime, _, _ = rig
    assert client.get("/api/v1/recording").json()["recording"] is False
    refused(client.post("/api/v1/recording/stop", json={}), 409, "not recording")
    assert client.post("/api/v1/recording/start", json={"name": "one"}).status_code == 200
    assert client.get("/api/v1/recording").json()["recording"] is True
    busy = client.post("/api/v1/recording/start", json={"name": "two"})
    refused(busy, 409, f"already recording to {tmp_path / 'recordings' / 'one.mcap'}")
    assert client.post("/api/v1/recording/stop", json={}).status_code == 200
    again = client.post("/api/v1/recording/start", json={"name": "one"})  # that file exists
    refused(again, 409, f"a recording {tmp_path / 'recordings' / 'one.mcap'} exists already")
    assert runtime.recording.status() is None


def test_a_ready_trial_locks_caps_layers_and_route_with_the_reason_and_notes_each_attempt(study_rig) -> None:
    """(The camera lock needs a 3D view: tests/test_study_lock.py tries it over a real server.)"""
    client, runtime = study_rig
    assert client.post("/api/v1/study/participant", json={"participant": 1}).status_code == 200
    reason = runtime.study.lock_reason()
    assert reason is not None
    caps_before, route_before = runtime.arbiter.caps, runtime.goals.status().active_route
    for method, path, body, what in (
        ("PUT", "/api/v1/teleop/caps", {"max_linear_mps": 0.01, "max_angular_rps": 0.1}, "a speed-cap change"),
        ("POST", "/api/v1/goals", {"route": None}, "a route change to None"),
    ):
        r = client.request(method, path, json=body)
        refused(r, 409, f"{what} refused: {reason}")
        assert runtime.events[-1].kind == "study_refused"
        assert runtime.events[-1].data == {"what": what, "by": "testclient:50000"}
    assert runtime.arbiter.caps == caps_before and runtime.goals.status().active_route == route_before


def test_caps_and_reset_are_credited_to_the_lease_holder_and_the_sender(rig, caplog) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    client, runtime, _, events = rig
    lease_id = client.post("/api/v1/lease/acquire", json={"holder": "desk"}).json()["lease_id"]
    assert client.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.1, "max_angular_rps": 1.0}).status_code == 200
    assert client.put("/api/v1/teleop/caps", json={"max_linear_mps": 9.0, "max_angular_rps": 1.0}).status_code == 422
    caps = [r for r in caplog.records if getattr(r, "audit", None) == "caps"]
    assert [(r.holder, r.max_linear_mps) for r in caps] == [("desk", 0.1), ("desk", 9.0)]
    runtime.arbiter.estop("pytest")
    assert client.post("/api/v1/estop/reset", json={"lease_id": lease_id}).status_code == 200
    reset = [e for e in events if e.kind == "estop_reset"][-1]
    assert reset.data["sender"] == "rest testclient:50000"


def test_goals_on_a_link_that_times_nothing(tmp_path) -> None:
    """A real robot's link has no `select_route`: showing a route still works."""
    link = RecordingLink()
    link.start()
    config = parse_config({"link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
                           "scene": {"enabled": False}}, REPO / "configs")
    runtime = Runtime(config, link=link, with_viewer=False)
    try:
        with local_test_client(create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False)) as client:
            route = next(iter(client.get("/api/v1/goals").json()["routes"]))
            r = client.post("/api/v1/goals", json={"route": route})
            assert r.status_code == 200 and r.json()["active_route"] == route, r.text
    finally:
        runtime.arbiter.close()


@pytest.fixture
def view_rig(tmp_path):
    """`rig` with the runtime's own 3D view: its viser server on a free loopback port, no page
    connected (so no view has a console tag), and the paper's study loaded."""
    from rf.study.design import load_study
    from server.study import StudyRunner
    from server.threaded import free_port
    from study_support import study_file

    link = RouteLink()
    link.start()
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
        "scene": {"enabled": False},
        "record": {"dir": str(tmp_path / "recordings")},
        "server": {"viser_port": free_port()},
    }, REPO / "configs")
    runtime = Runtime(config, link=link, with_viewer=True)
    runtime.viewer.start()
    runtime.study = StudyRunner(runtime, load_study(study_file(tmp_path)))
    try:
        with local_test_client(create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False)) as client:
            yield client, runtime
    finally:
        runtime.viewer.close()
        runtime.arbiter.close()


def test_layers_and_point_size_change_together_and_a_trial_refuses_only_a_layer_that_differs(view_rig) -> None:
    client, runtime = view_rig
    viewer = runtime.viewer
    assert client.put("/api/v1/view", json={"layers": {"grid": False}, "point_size_m": 0.02}).json() == {
        "ok": True, "detail": ""}
    assert viewer.layers["grid"] is False and viewer.point_size_m == 0.02
    assert client.post("/api/v1/study/participant", json={"participant": 1}).status_code == 200
    reason = runtime.study.lock_reason()
    shown = viewer.layers
    flipped = next(name for name in shown if name != "grid")
    r = client.put("/api/v1/view", json={"layers": {"grid": False, flipped: not shown[flipped]}})
    refused(r, 409, f"a layer change {({flipped: not shown[flipped]})} refused: {reason}")  # only what changes
    assert viewer.layers == shown and runtime.events[-1].kind == "study_refused"
    same = client.put("/api/v1/view", json={"layers": shown, "point_size_m": 0.03})  # no layer changes: taken
    assert same.status_code == 200, same.text
    assert viewer.layers == shown and viewer.point_size_m == 0.03


def test_a_camera_change_is_refused_while_locked_and_needs_a_connected_view(view_rig) -> None:
    client, runtime = view_rig
    none_here = "no connected 3D view has this console tag"
    refused(client.put("/api/v1/camera", json={"mode": "follow", "console_tag": "abcdefgh12"}), 404, none_here)
    assert client.post("/api/v1/study/participant", json={"participant": 1}).status_code == 200
    lock = runtime.study.camera_lock
    other = "follow" if lock == "free" else "free"
    refused(client.put("/api/v1/camera", json={"mode": other, "console_tag": "abcdefgh12"}), 409,
            f"a camera switch to {other} (locked to {lock}) refused: {runtime.study.lock_reason()}")
    assert runtime.events[-1].kind == "study_refused"
    # The locked mode itself is not refused (it then looks for the page's views).
    refused(client.put("/api/v1/camera", json={"mode": lock, "console_tag": "abcdefgh12"}), 404, none_here)


@pytest.fixture
def replaying(tmp_path):
    """(client, link, path): the app over a ReplayLink (not started: no player thread moves its
    position) of a 2 s recording of odometry written here."""
    from rf.links.base import Odometry
    from rf.links.replay import ReplayLink, ReplayLinkConfig
    from rf.record.config import RecordConfig
    from rf.record.recorder import SessionRecorder

    path = tmp_path / "drive.mcap"
    now_s = [100.0]  # each sample received at its own stamp: a 2 s recording
    recorder = SessionRecorder(path, RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity(), clock=lambda: now_s[0])
    recorder.start(thread=False)
    for i in range(5):
        now_s[0] = 100.0 + 0.5 * i
        recorder.on_odometry(Odometry(now_s[0], vtf.SE3.from_translation(np.array([0.1 * i, 0.0, 0.0]))))
    recorder.write_pending()
    recorder.close()
    link = ReplayLink(ReplayLinkConfig(file=path))
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}}, "scene": {"enabled": False},
        "record": {"dir": str(tmp_path / "recordings")},
    }, REPO / "configs")
    runtime = Runtime(config, link=link, with_viewer=False)
    try:
        with local_test_client(create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False)) as client:
            yield client, link, path
    finally:
        runtime.arbiter.close()
        link.close()


def test_session_shows_the_replay_when_the_link_replays_a_recording(replaying) -> None:
    client, link, path = replaying
    session = client.get("/api/v1/session").json()
    assert session["replay"] == link.state() and session["replay"]["file"] == str(path)
    assert session["replay"]["duration_s"] == pytest.approx(2.0) and session["recording"]["recording"] is False


class TaggedViews:
    """The 3D view's side of PUT /camera and of view/stream and view/splats, for views no browser
    has to open: each view's console tag (`views`: client id → tag), the mode and followed robot
    each was set to, and the ids of views that disconnected after the route listed them (the real
    viewer then raises KeyError). Each view has the real live-cloud budget the configured `viewer`
    section gives it (`budgets`), its splat detail (`details`) and a scene of SCENE_GAUSSIANS of
    which view n has n × 100 (so each view's report shows which view it is)."""

    SCENE_GAUSSIANS = 5000

    def __init__(self, views: dict[int, str], gone: tuple[int, ...] = (), viewer_config=None) -> None:
        from rf.fusion.view_budget import ViewBudget

        self.views, self.gone = views, gone
        self.modes: dict[int, tuple[str, str | None]] = {}
        self.budgets = {cid: ViewBudget.of(viewer_config) for cid in views} if viewer_config is not None else {}
        self.details = dict.fromkeys(views, "whole")

    def client_ids_for_tag(self, tag: str) -> list[int]:
        return [cid for cid, t in self.views.items() if t == tag]

    def set_camera_mode(self, client_id: int, mode: str, robot: str | None = None) -> None:
        if client_id in self.gone:
            raise KeyError(f"no viewer client {client_id}")
        self.modes[client_id] = (mode, robot)

    def budget_reports(self, client_ids: list[int]):
        return {cid: self.budgets[cid].report() for cid in client_ids if cid in self.budgets}

    def scene_progress(self, client_id: int) -> tuple[int, int]:
        return 100 * client_id, self.SCENE_GAUSSIANS

    def splat_detail(self, client_id: int) -> str:
        return self.details[client_id]

    def set_splat_detail(self, client_ids: list[int], detail: str) -> None:
        for cid in client_ids:
            self.details[cid] = detail

    def set_budget_override(self, client_ids: list[int], mbps: float | None) -> None:
        for cid in client_ids:
            self.budgets[cid].set_override(mbps)


ROBOT_A_RGB, ROBOT_B_RGB = (230, 120, 30), (40, 150, 230)


@pytest.fixture
def fleet_rig(tmp_path):
    """Two robots served in process: a (the default, on a route-timing link) and b, each with its
    own recording link, arbiter and lease."""
    from server.fleet import Fleet

    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
        "scene": {"enabled": False},
        "record": {"dir": str(tmp_path / "recordings")},
    }, REPO / "configs")
    links = {"a": RouteLink(), "b": RecordingLink()}
    for link in links.values():
        link.start()
    a = Runtime(config, link=links["a"], with_viewer=False, name="a", colour=ROBOT_A_RGB)
    b = Runtime(config, link=links["b"], name="b", colour=ROBOT_B_RGB, host=a)
    try:
        with local_test_client(create_app(Fleet([a, b]), AuthPolicy(None, loopback=True), manage_runtime=False)) as client:
            yield client, a, b, links
    finally:
        a.arbiter.close()
        b.arbiter.close()


def test_the_robots_listing_says_each_robots_state_the_default_first(fleet_rig) -> None:
    from rf.links.base import Odometry

    client, a, b, links = fleet_rig
    listed = client.get("/api/v1/robots").json()["robots"]
    assert listed == [
        {"name": "a", "colour": list(ROBOT_A_RGB), "default": True, "link_state": "connected", "lease_holder": None,
         "estop": False, "pose_world": None},  # no odometry yet: no pose
        {"name": "b", "colour": list(ROBOT_B_RGB), "default": False, "link_state": "connected", "lease_holder": None,
         "estop": False, "pose_world": None},
    ]
    # b alone leased, e-stopped, its link down and its odometry in: only b's entry says so.
    assert client.post("/api/v1/robots/b/lease/acquire", json={"holder": "desk-b"}).status_code == 200
    b.arbiter.estop("pytest")
    links["b"]._set_status(LinkState.DISCONNECTED, "cable out")
    T_odom_base = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_z_radians(0.3), np.array([0.5, 0.2, 0.0]))
    b.poses.add(Odometry(b.link_now_s(), T_odom_base))
    x_m, y_m, yaw_rad = b.pose_2d()
    assert len({x_m, y_m, yaw_rad}) == 3  # three different numbers: a swapped field would show
    listed = client.get("/api/v1/robots").json()["robots"]
    assert listed[0] == {"name": "a", "colour": list(ROBOT_A_RGB), "default": True, "link_state": "connected",
                         "lease_holder": None, "estop": False, "pose_world": None}
    assert listed[1] == {"name": "b", "colour": list(ROBOT_B_RGB), "default": False, "link_state": "disconnected",
                         "lease_holder": "desk-b", "estop": True,
                         "pose_world": {"x_m": x_m, "y_m": y_m, "yaw_rad": yaw_rad}}


def test_a_robots_own_routes_act_on_that_robot_and_an_unknown_one_is_404_naming_the_served(fleet_rig) -> None:
    client, a, b, links = fleet_rig
    r = client.post("/api/v1/robots/b/lease/acquire", json={"holder": "desk-b"})
    assert r.status_code == 200 and b.arbiter.lease_holder == "desk-b" and a.arbiter.lease_holder is None
    twist = {"lease_id": r.json()["lease_id"], "linear_mps": 0.04, "angular_rps": 0.0}
    taken = {name: [] for name in "ab"}
    for name, runtime in (("a", a), ("b", b)):
        runtime.arbiter.targets.subscribe(taken[name].append)
    r = client.post("/api/v1/robots/b/drive", json=twist)
    assert r.status_code == 200, r.text
    assert [t.linear_mps for t in taken["b"]] == [0.04] and taken["a"] == []
    assert client.post("/api/v1/drive", json=twist).status_code == 409  # /api/v1/...: the default robot, a
    b.arbiter.estop("pytest")
    assert client.get("/api/v1/robots/b/state").json()["estop"] is True
    assert client.get("/api/v1/state").json()["estop"] is False
    served = "robots: a, b"
    # (An unknown robot is 404 before the body is read: drive's empty body would be 422.)
    for method, path in (("GET", "/api/v1/robots/c/state"), ("POST", "/api/v1/robots/c/stop"),
                         ("POST", "/api/v1/robots/c/lease/acquire"), ("POST", "/api/v1/robots/c/drive")):
        refused(client.request(method, path, json={}), 404, f"no robot named 'c' is served here; {served}")


def test_a_camera_change_reaches_every_view_of_the_console_following_the_named_robot(fleet_rig) -> None:
    client, a, _, _ = fleet_rig
    # Views 1 and 2 are this console's (1 closes while the route works), 3 is another console's.
    a.viewer = views = TaggedViews({1: "console-one", 2: "console-one", 3: "console-two"}, gone=(1,))
    body = {"mode": "follow", "console_tag": "console-one"}
    assert client.put("/api/v1/camera", json=body).json() == {"ok": True, "detail": "follow camera for 2 view(s)"}
    assert views.modes == {2: ("follow", None)}  # no robot named: the default robot
    assert client.put("/api/v1/camera", json={**body, "robot": "b"}).status_code == 200
    assert views.modes == {2: ("follow", "b")}
    assert client.put("/api/v1/camera", json={**body, "mode": "free", "robot": "a"}).json()["detail"] == (
        "free camera for 2 view(s)")
    assert views.modes == {2: ("free", None)}  # the default robot by its name: the same as none
    refused(client.put("/api/v1/camera", json={**body, "robot": "c"}), 404,
            "no robot named 'c' is served here; robots: a, b")
    assert views.modes == {2: ("free", None)}


def test_a_locked_camera_refuses_only_the_other_mode_with_the_reason(fleet_rig, tmp_path) -> None:
    from rf.study.design import load_study
    from server.study import StudyRunner
    from study_support import study_file

    client, a, _, _ = fleet_rig
    a.study = StudyRunner(a, load_study(study_file(tmp_path)))
    assert client.post("/api/v1/study/participant", json={"participant": 1}).status_code == 200
    lock = a.study.camera_lock
    other = "follow" if lock == "free" else "free"
    a.viewer = views = TaggedViews({1: "console-one"})  # after the trial's set-up, which locks a real view
    refused(client.put("/api/v1/camera", json={"mode": other, "console_tag": "console-one"}), 409,
            f"a camera switch to {other} (locked to {lock}) refused: {a.study.lock_reason()}")
    assert a.events[-1].data == {"what": f"a camera switch to {other} (locked to {lock})", "by": "testclient:50000"}
    assert views.modes == {}
    assert client.put("/api/v1/camera", json={"mode": lock, "console_tag": "console-one"}).status_code == 200
    assert views.modes == {1: (lock, None)}


def test_a_consoles_stream_ceiling_and_splat_detail_reach_exactly_its_views_and_null_restores_the_ceiling(rig) -> None:
    import dataclasses

    client, runtime, _, _ = rig
    configured_mbps = runtime.config.viewer.max_mbps
    override_mbps = configured_mbps / 4  # below the configured ceiling, so it is the budget
    # Views 1 and 2 are this console's, 3 is another console's.
    runtime.viewer = views = TaggedViews({1: "console-one", 2: "console-one", 3: "console-two"},
                                         viewer_config=runtime.config.viewer)

    def shown(tag: str) -> list[dict]:
        r = client.get("/api/v1/view/stream", params={"console_tag": tag})
        assert r.status_code == 200, r.text
        return r.json()["views"]

    def expected(cid: int) -> dict:
        return {**dataclasses.asdict(views.budgets[cid].report()), "scene_gaussians": 100 * cid,
                "scene_total_gaussians": TaggedViews.SCENE_GAUSSIANS, "splat_detail": views.details[cid]}

    none_here = "no connected 3D view has this console tag"
    refused(client.put("/api/v1/view/stream", json={"console_tag": "console-six", "max_mbps": override_mbps}),
            404, none_here)
    refused(client.put("/api/v1/view/splats", json={"console_tag": "console-six", "detail": "preview"}), 404, none_here)
    assert shown("console-six") == []  # reading a tag with no view yet is not an error (it is still connecting)
    assert all(b.report().override_mbps is None for b in views.budgets.values())
    assert set(views.details.values()) == {"whole"}

    assert client.put("/api/v1/view/stream", json={"console_tag": "console-one", "max_mbps": override_mbps}).json() == {
        "ok": True, "detail": ""}
    assert [views.budgets[cid].report().override_mbps for cid in (1, 2, 3)] == [
        pytest.approx(override_mbps), pytest.approx(override_mbps), None]
    assert client.put("/api/v1/view/splats", json={"console_tag": "console-one", "detail": "preview"}).json() == {
        "ok": True, "detail": ""}
    assert views.details == {1: "preview", 2: "preview", 3: "whole"}
    one = shown("console-one")
    assert one == [expected(1), expected(2)]
    assert [(v["override_mbps"], v["budget_mbps"], v["splat_detail"]) for v in one] == [
        (pytest.approx(override_mbps), pytest.approx(override_mbps), "preview")] * 2
    assert shown("console-two") == [expected(3)]
    assert shown("console-two")[0]["budget_mbps"] == pytest.approx(configured_mbps)

    assert client.put("/api/v1/view/stream", json={"console_tag": "console-one", "max_mbps": None}).status_code == 200
    assert [(v["override_mbps"], v["budget_mbps"]) for v in shown("console-one")] == [
        (None, pytest.approx(configured_mbps))] * 2  # the configured ceiling again
    assert client.put("/api/v1/view/splats", json={"console_tag": "console-one", "detail": "whole"}).status_code == 200
    assert views.details == {1: "whole", 2: "whole", 3: "whole"}


def test_goals_show_every_field_of_the_trackers_progress(rig) -> None:
    client, runtime, _, _ = rig
    route = sorted(client.get("/api/v1/goals").json()["routes"])[0]
    assert client.post("/api/v1/goals", json={"route": route}).status_code == 200
    goals = runtime.goals.status().routes[route]

    def expected() -> dict:
        s = runtime.goals.status()
        return {"routes": {k: [list(g) for g in v] for k, v in s.routes.items()}, "active_route": s.active_route,
                "next_index": s.next_index, "reached": s.reached, "started_s": s.started_s,
                "finished_s": s.finished_s,
                "events": [{"stamp_s": e.stamp_s, "kind": e.kind, "message": e.message} for e in s.events]}

    runtime.goals.update(*goals[0], stamp_s=runtime.goals.status().started_s + 3.0)
    partway = client.get("/api/v1/goals").json()
    assert partway == expected()
    assert (partway["next_index"], partway["reached"], partway["finished_s"]) == (1, 1, None)
    assert partway["started_s"] is not None and [e["kind"] for e in partway["events"][-2:]] == ["route_started", "goal_reached"]
    for i, goal in enumerate(goals[1:], start=2):
        runtime.goals.update(*goal, stamp_s=partway["started_s"] + 3.0 * i)
    finished = client.get("/api/v1/goals").json()
    assert finished == expected()
    assert (finished["next_index"], finished["reached"]) == (None, len(goals))
    assert finished["finished_s"] == pytest.approx(partway["started_s"] + 3.0 * len(goals))


def test_the_xr_mode_is_refused_only_for_the_other_mode_while_a_trial_locks_the_camera(study_rig) -> None:
    client, runtime = study_rig
    assert client.post("/api/v1/study/participant", json={"participant": 1}).status_code == 200
    lock = runtime.study.camera_lock
    other = "follow" if lock == "free" else "free"
    refused(client.put("/api/v1/xr/mode", json={"mode": other}), 409,
            f"an XR mode switch to {other} (locked to {lock}) refused: {runtime.study.lock_reason()}")
    assert runtime.events[-1].data == {"what": f"an XR mode switch to {other} (locked to {lock})",
                                       "by": "testclient:50000"}
    assert client.put("/api/v1/xr/mode", json={"mode": lock}).json() == {"ok": True, "detail": f"{lock} view"}


def test_the_replay_routes_refuse_with_409_when_the_link_is_not_a_replay(rig) -> None:
    client, _, _, _ = rig
    not_replaying = "this server is not replaying (link.type is not replay)"
    refused(client.get("/api/v1/replay"), 409, not_replaying)
    for path, body in (("pause", {"paused": True}), ("seek", {"position_s": 0.0}), ("rate", {"rate": 2.0})):
        refused(client.post(f"/api/v1/replay/{path}", json=body), 409, not_replaying)


def test_the_replay_routes_pause_seek_and_rate_the_link_and_show_its_state(replaying) -> None:
    client, link, path = replaying

    def taken(r) -> dict:
        assert r.status_code == 200, r.text
        assert r.json() == link.state()
        return r.json()

    start = taken(client.get("/api/v1/replay"))
    assert (start["file"], start["position_s"], start["rate"], start["paused"]) == (str(path), 0.0, 1.0, False)
    assert taken(client.post("/api/v1/replay/pause", json={"paused": True}))["paused"] is True
    assert taken(client.post("/api/v1/replay/pause", json={"paused": False}))["paused"] is False
    assert taken(client.post("/api/v1/replay/seek", json={"position_s": 1.5}))["position_s"] == pytest.approx(1.5)
    assert taken(client.post("/api/v1/replay/rate", json={"rate": 4.0}))["rate"] == 4.0
    beyond = client.post("/api/v1/replay/seek", json={"position_s": 3.0})  # past the 2 s recording
    refused(beyond, 422, "position_s must be in [0, 2.000], not 3.0")
    assert link.state()["position_s"] == pytest.approx(1.5)
