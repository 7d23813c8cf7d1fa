"""The study's condition lock as the console shows it, in Debian's Chromium (Playwright), against a
real server driving the simulator, a study loaded and a scripted participant (REST).

P01's last trial (C3: fusion, follow camera) is made the one left by writing the first two as
completed into results.csv. While it is ready and while it runs, every control its condition fixes
(layers, camera mode, route, speed caps) is disabled in the console, shows the condition's values,
and says why (the note beside the layers and each control's tooltip); once the trial is completed
(the participant's last) they are enabled again and the note is gone. Screenshots under
/work/notes/shots/study when that folder's parent exists (else the test's tmp folder).
"""

from __future__ import annotations

import os
import pathlib

import pytest
import yaml

from conftest import require
from rf.config import parse_config
from rf.study.design import load_study
from rf.study.results import TrialResult, append_row
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.study import StudyRunner
from server.threaded import ThreadedServer, free_port
from support import wait_for
from test_console_browser import BENIGN, CHROMIUM, CHROMIUM_ARGS
from test_study import CAP_ANGULAR, CAP_LINEAR, ScriptedParticipant, wait_trial

pytestmark = pytest.mark.browser
REPO = pathlib.Path(__file__).resolve().parent.parent
SHOTS = pathlib.Path("/work/notes/shots/study")

# Every control a condition fixes, as the console's page names them.
LOCKED = "[...document.querySelectorAll('#layers input, #cap-v, #cap-w, #route, .seg button')]"


def study_file(tmp_path: pathlib.Path) -> pathlib.Path:
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    data["results_dir"] = str(tmp_path / "results")
    for condition in data["conditions"].values():  # a scripted participant needs no safety margin
        condition["max_linear_mps"], condition["max_angular_rps"] = CAP_LINEAR, CAP_ANGULAR
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def completed(trial, goals: int) -> TrialResult:
    return TrialResult(participant=f"P{trial.participant:02d}", trial_id=f"P{trial.participant:02d}-{trial.position}",
                       order_index=trial.position, condition=trial.condition, route=trial.route, status="completed",
                       start_time_utc="2026-01-01T00:00:00Z", end_time_utc="2026-01-01T00:01:00Z", task_time_s=60.0,
                       splits_s=[20.0] * goals, collisions=0, estops=0, path_length_m=4.4, mean_speed_mps=0.07,
                       max_speed_mps=0.2, recording="")


def controls(page) -> list[dict]:
    return page.evaluate(f"""() => {LOCKED}.map((el) => ({{
        id: el.dataset.layer || el.dataset.mode || el.id, disabled: el.disabled, title: el.title,
        checked: el.type === "checkbox" ? el.checked : null, on: el.classList.contains("on")}}))""")


@pytest.mark.timeout(600)
def test_the_console_disables_what_the_trials_condition_fixes_and_says_why(tmp_path) -> None:
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    shots = SHOTS if SHOTS.parent.is_dir() else tmp_path
    shots.mkdir(exist_ok=True)
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "speed_factor": 2.0,
                 "camera": {"width": 96, "height": 54, "rate_hz": 5}},
        "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "scene": {"maze": {"n_gaussians": 4000, "seed": 0}},
        "viewer": {"cloud_rate_hz": 3, "camera_rate_hz": 10},
        "localise": {"enabled": False},  # exact odometry: the participant drives by the shown pose
        "teleop": {"max_linear_mps": 0.22, "max_angular_rps": 2.0, "lease_timeout_s": 30.0,
                   "ramp_linear_mps_per_tick": 0.05, "ramp_angular_rps_per_tick": 0.5},
        "server": {"viser_port": free_port()},
    }, REPO / "configs")
    runtime = Runtime(config)
    runner = runtime.study = StudyRunner(runtime, load_study(study_file(tmp_path)))
    session = runner.sessions[0]
    for trial in session[:2]:
        append_row(runner.results_path, completed(trial, 3), 3)
    last = session[2]
    condition = runner.design.conditions[last.condition]
    served = ThreadedServer(runtime, AuthPolicy(None, loopback=True), start_timeout_s=120)
    http = served.http
    errors: list[str] = []
    participant = None
    try:
        wait_for(lambda: runtime.link.connected, 30, "the sim link")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" and not any(b in m.text for b in BENIGN) else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(served.url + "/")
            page.wait_for_function("() => window.rf && window.rf.state && document.querySelectorAll('#layers input').length",
                                   timeout=60_000)
            free = controls(page)
            assert free and not any(c["disabled"] for c in free), free  # no trial: nothing locked
            assert page.locator("#lock-note").is_hidden()

            lease_id = http.post("/api/v1/lease/acquire", json={"holder": "P01"}).json()["lease_id"]
            participant = ScriptedParticipant(http, lease_id)
            status = http.post("/api/v1/study/participant", json={"participant": 1, "lease_id": lease_id}).json()
            assert status["phase"] == "ready" and status["trial"]["position"] == 3, status
            reason = http.get("/api/v1/state").json()["study"]["lock_reason"]
            assert reason and f"P01 trial 3 ({last.condition} on route {last.route}) is ready" in reason

            for phase in ("ready", "running"):
                if phase == "running":
                    assert http.post("/api/v1/study/start", json={"lease_id": lease_id}).status_code == 200
                    reason = http.get("/api/v1/state").json()["study"]["lock_reason"]
                page.wait_for_function("(r) => document.getElementById('lock-note').textContent === 'Locked: ' + r",
                                       arg=reason, timeout=30_000)
                shown = controls(page)
                assert all(c["disabled"] and c["title"] == reason for c in shown), shown
                layers = {c["id"]: c["checked"] for c in shown if c["checked"] is not None}
                assert layers == dict(condition.layers), layers  # the condition's layers, all of them
                assert [c["id"] for c in shown if c["on"]] == [condition.camera]  # its camera mode
                assert page.locator("#lock-note").is_visible()
                page.screenshot(path=str(shots / f"console-study-locked-{phase}.png"))
                # A click on a disabled control changes nothing (the server would refuse it too).
                page.locator("#layers input[data-layer='grid']").click(force=True)
                assert http.get("/api/v1/state").json()["layers"]["grid"] is False

            wait_trial(http, f"P01's last trial ({last.condition} on route {last.route})")
            assert http.get("/api/v1/study").json()["phase"] == "done"
            page.wait_for_function("() => document.getElementById('lock-note').hidden", timeout=30_000)
            after = controls(page)
            assert not any(c["disabled"] for c in after), after
            assert all(c["title"] == "" for c in after), after  # no stale reason left in a tooltip
            page.screenshot(path=str(shots / "console-study-unlocked-after.png"))
            browser.close()
    finally:
        if participant is not None:
            participant.close()
        served.close()
    assert participant.refused == []
    assert not errors, errors


def test_the_console_shows_the_simulators_lag_and_warns_above_its_bound(tmp_path) -> None:
    """A simulator asked to run faster than this machine can (2 kHz physics at 50×: 100,000 steps a
    wall second) falls behind the wall clock: the telemetry's `sim lag` row says by how much, and
    above the bound the state gives (the teleop watchdog period) it says so in the warning colour."""
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    shots = SHOTS if SHOTS.parent.is_dir() else tmp_path
    shots.mkdir(exist_ok=True)
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "physics_hz": 2000.0, "speed_factor": 50.0,
                 "camera": {"enabled": False}},
        "scene": {"enabled": False},
        "server": {"viser_port": free_port()},
    }, REPO / "configs")
    served = ThreadedServer(Runtime(config), AuthPolicy(None, loopback=True), start_timeout_s=120)
    try:
        bound_s = served.http.get("/api/v1/state").json()["link_lag_bound_s"]
        assert bound_s == config.teleop.watchdog_s
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(served.url + "/")
            page.wait_for_function("() => document.getElementById('t-lag').dataset.over === 'yes'", timeout=60_000)
            lag = page.evaluate("() => ({text: document.getElementById('t-lag').textContent, state: window.rf.state.link_lag_s,"
                                " color: getComputedStyle(document.getElementById('t-lag')).color,"
                                " normal: getComputedStyle(document.getElementById('t-rate').parentElement).color,"
                                " warn: getComputedStyle(document.documentElement).getPropertyValue('--warn').trim()})")
            assert lag["state"] > bound_s
            assert lag["text"].endswith(f" ms (over {bound_s * 1000:.0f})"), lag
            assert float(lag["text"].split(" ms")[0]) > bound_s * 1000
            assert lag["color"] != lag["normal"] and lag["warn"] == "#e0b030", lag  # the warning colour
            page.locator(".telemetry").screenshot(path=str(shots / "console-sim-lag-warning.png"))
            browser.close()
    finally:
        served.close()
