"""The operator console in Debian's Chromium (Playwright), against a real server driving the simulator.

One server and one browser for the module; a light config (few Gaussians, a small sim camera) so
software WebGL on a 2-core machine keeps up. Waits poll the server's own state, never fixed sleeps.
"""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
import time
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from rf.config import parse_config
from server.auth import AuthPolicy
from server.runtime import Runtime
from conftest import require
from support import wait_for
from server.threaded import ThreadedServer as Served, free_port

pytestmark = pytest.mark.browser
REPO = pathlib.Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--no-first-run", "--disable-sync", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
]
# Known, harmless upstream messages: swiftshader's performance notes, and three.js complaining when it
# bounds viser's splat quad, whose "position" attribute is 2-D (viser client
# src/Splatting/GaussianSplatsHelpers.ts: itemSize 2), so the missing z reads as NaN.
# A pad the browser does not map as "standard": stick on axes 3/2, deadman on button 5.
NONSTANDARD_PAD = {"linear_axis": 3, "angular_axis": 2, "deadman_button": 5, "invert_linear": True, "invert_angular": True}
BENIGN = (
    "GPU stall due to ReadPixels",
    'computeBoundingSphere(): Computed radius is NaN. The "position" attribute is likely to have NaN values. Ts',
)


def light_browser_config():
    """The simulator with few Gaussians and a small camera, so software WebGL on 2 cores keeps up."""
    return parse_config(
        {
            "link": {"type": "sim", "maze": "maze.yaml", "route": "A",
                     "camera": {"width": 96, "height": 54, "rate_hz": 5}},
            "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
            "scene": {"maze": {"n_gaussians": 4000, "seed": 0}},
            # The view gets a quarter of the splats first, then the rest (as a 200k+ scene would).
            "viewer": {"cloud_rate_hz": 3, "camera_rate_hz": 10, "gamepad": NONSTANDARD_PAD,
                       "scene_preview_gaussians": 1000},
            "teleop": {"lease_timeout_s": 10.0},  # software WebGL can stall the page for seconds
            "server": {"viser_port": free_port()},
        },
        REPO / "configs",
    )


@pytest.fixture(scope="module")
def console():
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    runtime = Runtime(light_browser_config())
    served = Served(runtime, AuthPolicy(None, loopback=True))
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 800, "height": 480})
        page.on("console", lambda m: errors.append(f"{m.text} @ {m.location}") if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("response", lambda r: errors.append(f"HTTP {r.status} {r.url}") if r.status >= 400 else None)
        page.goto(served.url + "/")
        wait_for(lambda: runtime.viewer.clients(), 30, "the 3D view to connect")
        page.wait_for_function("() => window.rf && window.rf.state && window.rf.state.link_state === 'connected'",
                               timeout=30_000)
        yield page, runtime, errors
        browser.close()
    served.close()


def pose(runtime: Runtime) -> tuple[float, float, float]:
    p = runtime.pose_2d()
    assert p is not None
    return p


def wait_stopped(runtime: Runtime, timeout_s: float = 10.0) -> None:
    wait_for(lambda: runtime.arbiter.state().command.is_zero, timeout_s, "the commanded velocity to be zero")


def assert_drove_along_heading_then_held(runtime: Runtime, x0: float, y0: float, yaw0: float) -> None:
    """Since (x0, y0, yaw0) the robot moved forward along its heading (not sideways), and now,
    stopped, it holds still: its odometry does (the pose shown may still take a localiser
    correction, at most 0.1 m/s: 3 mm a camera frame)."""
    x1, y1, _ = pose(runtime)
    along = (x1 - x0) * math.cos(yaw0) + (y1 - y0) * math.sin(yaw0)
    across = -(x1 - x0) * math.sin(yaw0) + (y1 - y0) * math.cos(yaw0)
    assert along > 0.01 and abs(across) < 0.3 * along
    # Odometry lags the command by a sample or two: once it says the wheels stand still, they stay.
    wait_for(lambda: (o := runtime.poses.latest()) is not None and o.linear_mps == 0.0 and o.angular_rps == 0.0, 5,
             "the odometry to report the wheels at rest")
    before = runtime.raw_pose_now().translation()
    time.sleep(0.3)  # stopped means stopped
    assert np.linalg.norm(runtime.raw_pose_now().translation()[:2] - before[:2]) < 0.001


def wait_view_frames(page, n: int) -> None:
    """Until the 3D view has drawn `n` more frames (view_governor.js counts them)."""
    view = next(f for f in page.frames if "/viewer/" in f.url)  # another origin: evaluated in its own frame
    start = view.evaluate("() => window.rfViewGovernor.frames")
    view.wait_for_function(f"() => window.rfViewGovernor.frames >= {start + n}", timeout=30_000)


@contextlib.contextmanager
def driving_with_key(page, runtime: Runtime, key: str) -> Iterator[None]:
    """Focus the console, hold `key` until the arbiter drives; the key is let go on exit."""
    page.locator("body").click(position={"x": 400, "y": 20})  # focus the console, not a control
    page.keyboard.down(key)
    try:
        wait_for(lambda: runtime.arbiter.state().command.linear_mps > 0, 30, "the robot to drive")
        yield
    finally:
        page.keyboard.up(key)


def test_console_loads_without_errors(console) -> None:
    page, runtime, errors = console
    assert page.title().startswith("Reality Fusion")
    assert page.locator("#estop").is_visible()
    assert page.locator("#link-state").inner_text() == "connected"
    real = [e for e in errors if not any(b in e for b in BENIGN)]
    assert real == []


def test_the_uplink_row_shows_the_transport_and_its_figures(console) -> None:
    """The sim's default transport (compressedDepth rvl) with its measured Mbit/s, rate and age."""
    page, _, _ = console
    page.wait_for_function(r"""() => /^\d+\.\d Mbit\/s · \d+ Hz · \d+ ms · compressedDepth rvl \(16UC1\) \+ rgb8 colour$/
        .test(document.getElementById("t-uplink").textContent)""", timeout=15_000)
    assert "decode" in page.locator("#t-uplink").get_attribute("title")


def hold_w_until_it_moves_then_release(page, runtime: Runtime, stop_within_s: float = 10.0) -> None:
    """Focus the console, hold W until the robot has moved 1 cm, let go: it stops within
    `stop_within_s`, having driven along its heading, and holds still."""
    page.locator("body").click(position={"x": 400, "y": 20})  # focus the console, not a control
    x0, y0, yaw0 = pose(runtime)
    page.keyboard.down("w")
    try:
        wait_for(lambda: math.hypot(pose(runtime)[0] - x0, pose(runtime)[1] - y0) > 0.01, 30, "the robot to move")
    finally:
        page.keyboard.up("w")
    wait_stopped(runtime, stop_within_s)
    assert_drove_along_heading_then_held(runtime, x0, y0, yaw0)


def test_holding_w_drives_forward_and_release_stops(console) -> None:
    page, runtime, _ = console
    hold_w_until_it_moves_then_release(page, runtime)


def test_estop_button_stops_robot(console) -> None:
    page, runtime, _ = console
    with driving_with_key(page, runtime, "ArrowUp"):
        page.locator("#estop").click()
        wait_for(lambda: runtime.arbiter.state().estop, 10, "the e-stop to latch")
        wait_stopped(runtime, timeout_s=1.0)
    page.wait_for_selector("#estop-reset:not([hidden])", timeout=10_000)
    page.locator("#estop-reset").click()
    wait_for(lambda: not runtime.arbiter.state().estop, 10, "the e-stop reset")


def test_hidden_tab_stops_robot(console) -> None:
    page, runtime, _ = console
    try:
        with driving_with_key(page, runtime, "w"):
            page.evaluate("""() => { Object.defineProperty(document, 'hidden', {value: true, configurable: true});
                                     document.dispatchEvent(new Event('visibilitychange')); }""")
            wait_stopped(runtime, timeout_s=5.0)
    finally:
        page.evaluate("() => { delete document.hidden; }")


def test_gamepad_drives_with_trigger_and_a_held_trigger_never_resumes(console) -> None:
    """Browser Gamepad API (a pad emulated in the page): stick drives while the trigger is held;
    a trigger already held (at load, or through a stop) must be let go and pressed again."""
    page, runtime, _ = console
    page.locator("body").click(position={"x": 400, "y": 20})
    page.evaluate("""() => {
        window.__pad = {axes: [0, -1], trigger: 1};  // stick forward, trigger held from the start
        navigator.getGamepads = () => [{id: "Xbox pad", mapping: "standard", axes: window.__pad.axes,
            buttons: Array.from({length: 8}, (_, i) => ({value: i === 7 ? window.__pad.trigger : 0}))}];
    }""")
    set_trigger = lambda value: page.evaluate(f"() => {{ window.__pad.trigger = {value}; }}")  # noqa: E731
    try:
        page.keyboard.press("Space")  # a stop while the trigger is held
        time.sleep(1.0)
        assert runtime.arbiter.state().command.is_zero, "a trigger held through a stop resumed driving"
        set_trigger(0)
        time.sleep(0.3)
        set_trigger(1)
        wait_for(lambda: runtime.arbiter.state().command.linear_mps > 0, 30, "the gamepad to drive")
        set_trigger(0)  # deadman let go
        wait_stopped(runtime, timeout_s=5.0)
    finally:
        page.evaluate("() => { window.__pad = {axes: [0, 0], trigger: 0}; }")
    wait_stopped(runtime)


def test_a_non_standard_gamepad_drives_only_with_its_configured_mapping(console) -> None:
    """mapping !== "standard": its indices are not the standard ones. Without viewer.gamepad it shows
    a message and never drives (here its button 7 is held and axis 1 pushed, as a standard pad's
    would be); with the mapping the server sends, its own stick and deadman drive."""
    page, runtime, _ = console
    page.locator("body").click(position={"x": 400, "y": 20})
    assert page.evaluate("() => window.rf.cfg.gamepad") == NONSTANDARD_PAD
    page.evaluate("""() => {
        window.__cfgPad = window.rf.cfg.gamepad; window.rf.cfg.gamepad = null;  // as if not configured
        window.__pad = {axes: [0, -1, 0, 0], buttons: [0, 0, 0, 0, 0, 0, 0, 1]};
        navigator.getGamepads = () => [{id: "Generic USB Joystick", mapping: "", axes: window.__pad.axes,
            buttons: window.__pad.buttons.map((value) => ({value}))}];
    }""")
    try:
        page.wait_for_selector("#pad-note:not([hidden])", timeout=5_000)
        assert "Generic USB Joystick" in page.locator("#pad-note").inner_text()
        assert "viewer.gamepad" in page.locator("#pad-note").inner_text()
        time.sleep(1.0)
        assert runtime.arbiter.state().command.is_zero, "an unmapped pad drove with standard indices"
        page.evaluate("""() => { window.rf.cfg.gamepad = window.__cfgPad;
            window.__pad.axes = [0, 0, 0, -1]; window.__pad.buttons = [0, 0, 0, 0, 0, 0, 0, 0]; }""")
        time.sleep(0.3)  # the deadman seen released once: armed
        page.evaluate("() => { window.__pad.buttons[5] = 1; }")
        wait_for(lambda: runtime.arbiter.state().command.linear_mps > 0, 30, "the mapped pad to drive")
        assert page.locator("#pad-note").is_hidden()
        page.evaluate("() => { window.__pad.buttons[5] = 0; }")
        wait_stopped(runtime, timeout_s=5.0)
    finally:
        page.evaluate("() => { navigator.getGamepads = () => []; window.rf.cfg.gamepad = window.__cfgPad; }")
    wait_stopped(runtime)


LAYOUT_SIZES = {"laptop-1280x720": (1280, 720, False), "monitor-1920x1080": (1920, 1080, False),
                "tablet-1024x768": (1024, 768, True)}  # fmt: skip
# The console's overlays; none may cover another or leave the window.
OVERLAYS = (".telemetry", ".settings", "#joystick", ".estop-box", ".keys")


@pytest.mark.timeout(400)  # a fresh tab loads the 3D view in software WebGL, slow under load
@pytest.mark.parametrize("size", list(LAYOUT_SIZES))
def test_layout_has_no_overlaps_and_one_place_per_control(console, tmp_path, size: str) -> None:
    page, runtime, _ = console
    width, height, touch = LAYOUT_SIZES[size]
    context = page.context.browser.new_context(viewport={"width": width, "height": height}, has_touch=touch)
    try:
        tab = context.new_page()
        tab.goto(page.url)
        tab.wait_for_function("() => window.rf && window.rf.state && document.querySelectorAll('#layers input').length")
        boxes = tab.evaluate("""(selectors) => selectors.map((s) => {
            const el = document.querySelector(s);
            const r = el.getBoundingClientRect();
            return {s, visible: getComputedStyle(el).display !== "none", l: r.left, t: r.top, r: r.right, b: r.bottom};
        })""", list(OVERLAYS))  # fmt: skip
        header = tab.evaluate("() => document.querySelector('.bar').getBoundingClientRect().bottom")
        shown = [b for b in boxes if b["visible"]]
        assert {b["s"] for b in shown} >= {".telemetry", ".settings", "#joystick", ".estop-box"}, boxes
        assert (".keys" in {b["s"] for b in shown}) is not touch  # no keyboard hint on a touch screen
        for b in shown:
            assert b["t"] >= header and b["l"] >= 0 and b["r"] <= width and b["b"] <= height, f"{b} leaves the window"
        for i, a in enumerate(shown):
            for b in shown[i + 1:]:
                apart = a["r"] <= b["l"] or b["r"] <= a["l"] or a["b"] <= b["t"] or b["b"] <= a["t"]
                assert apart, f"{a['s']} overlaps {b['s']} at {size}"
        # The widest values the telemetry writes stay inside its panel (they once pushed its value
        # column 50 px past the edge). Written and measured in one task: no update comes between.
        outside = tab.evaluate("""() => {
            const widest = {"t-loc": "degenerate · 0.96 · 12.3 cm", "t-points": "123,456 · 12,345 new",
                            "t-stream": "12.0/12.0 Mbit/s · 30 Hz · ≤ 8 fps · preview", "t-battery": "12.39 V · 100 %",
                            "t-scene": "loading: 123,456 of 1,234,567 splats (10 %), the rest on its way",
                            "t-uplink": "19.8 Mbit/s · 15 Hz · 148 ms · compressedDepth rvl (32FC1) + rgb8; jpeg compressed bgr8 colour · throttle 1000 ms"};
            for (const [id, text] of Object.entries(widest)) document.getElementById(id).textContent = text;
            const panel = document.querySelector(".telemetry").getBoundingClientRect();
            return [...document.querySelectorAll(".telemetry dt, .telemetry dd, .telemetry button")]
                .map((el) => [el.id || el.textContent.slice(0, 20), el.getBoundingClientRect()])
                .filter(([, r]) => r.left < panel.left - 0.5 || r.right > panel.right + 0.5)
                .map(([name, r]) => `${name}: ${r.left.toFixed(0)}-${r.right.toFixed(0)} px`);
        }""")
        assert not outside, f"telemetry values leave their panel at {size}: {outside}"
        # The 3D view's own panel repeats none of the console's controls.
        wait_for(lambda: len(runtime.viewer.clients()) >= 2, 30, "the tab's 3D view to connect")
        time.sleep(2.0)  # the view's panel settles (its camera dropdown goes once the console tag is read)
        view = tab.frame_locator("#view")
        for label in ("E-STOP", "Reset e-stop", "Speed caps", "Layers", "Camera"):
            assert view.get_by_text(label, exact=True).count() == 0, f"the viser panel shows {label!r}"
        assert tab.locator("#estop-reset").is_hidden()  # nothing latched: no reset offered
        # viser's "Software WebGL" notice (this Chromium renders with SwiftShader) is in view: no
        # console panel covers it (it sat under the telemetry panel, at viser's top-left).
        frame = next(f for f in tab.frames if "/viewer/" in f.url)  # another origin: evaluated in its own frame
        find = "[...document.querySelectorAll('.mantine-Notifications-notification')].find((e) => e.textContent.includes('Software WebGL'))"
        frame.wait_for_function(f"() => !!{find}", timeout=60_000)
        n = frame.evaluate(f"() => {{ const r = {find}.getBoundingClientRect(); return {{x: r.left, y: r.top, width: r.width, height: r.height}}; }}")
        at = tab.evaluate("() => { const r = document.querySelector('#view').getBoundingClientRect(); return [r.left, r.top]; }")
        n["x"], n["y"] = n["x"] + at[0], n["y"] + at[1]  # in the console's coordinates
        for b in shown:
            apart = b["r"] <= n["x"] or n["x"] + n["width"] <= b["l"] or b["b"] <= n["y"] or n["y"] + n["height"] <= b["t"]
            assert apart, f"{b['s']} covers viser's software-WebGL notice ({n}) at {size}"
        shot = tmp_path / f"console-{size}.png"
        tab.screenshot(path=str(shot))
        assert cv2.imread(str(shot)).shape[:2] == (height, width)
    finally:
        context.close()


def test_the_view_confirms_the_splat_preview_gets_the_whole_scene_and_can_keep_the_preview(console) -> None:
    """viser's own client answers the server's "do you have it" (a localStorage read) from the
    console's cross-site frame, where its storage is blocked: the whole scene follows the preview."""
    page, runtime, _ = console
    viewer = runtime.viewer
    wait_for(lambda: all(viewer.scene_progress(cid) == (4000, 4000) for cid in viewer.clients()), 20,
             "the whole scene confirmed by the view")
    page.wait_for_function("() => window.rf.stream && window.rf.stream.scene_gaussians === 4000", timeout=10_000)
    assert "preview" not in page.locator("#t-stream").inner_text()
    page.wait_for_function("() => document.getElementById('t-scene').textContent === '4,000 splats'", timeout=10_000)
    # "whole scene" off (for a slow link): the view goes back to the preview, and on again: the whole.
    box = page.locator("#whole-scene")
    (cid,) = viewer.client_ids_for_tag(page.evaluate("() => window.rf.tag"))
    box.uncheck()
    wait_for(lambda: viewer.splat_detail(cid) == "preview" and 0 < viewer.scene_progress(cid)[0] < 4000, 20,
             "the view on the preview")
    page.wait_for_function("() => document.getElementById('t-stream').textContent.includes('preview')", timeout=10_000)
    page.wait_for_function("() => /^preview: [0-9,]+ of 4,000 splats \\(\"whole scene\" off\\)$/"
                           ".test(document.getElementById('t-scene').textContent)", timeout=10_000)
    box.check()
    wait_for(lambda: viewer.scene_progress(cid) == (4000, 4000), 20, "the whole scene again")


def test_follow_moves_view_behind_robot_and_shows_splats(console, tmp_path) -> None:
    page, runtime, _ = console
    page.locator("#cam-follow").click()
    viewer = runtime.viewer

    def behind() -> bool:
        views = [v for v in viewer.clients().values() if v.mode == "follow"]
        if not views:
            return False
        T_world_base = runtime.pose_now()
        eye, _ = runtime.config.viewer.follow.eye_and_target(T_world_base)
        cam = np.asarray(views[0].client.camera.position)
        x, y, yaw = pose(runtime)
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        back = float((cam[:2] - np.array([x, y])) @ heading)
        return np.linalg.norm(cam - eye) < 0.03 and back < -0.1 and cam[2] > 0.2

    wait_for(behind, 40, "the follow camera to sit at its place behind and above the robot")
    assert page.locator("#cam-follow").get_attribute("class") == "on"
    wait_view_frames(page, 3)  # let the view render the new camera (a slow view renders seldom)
    # viser's software-WebGL notice (this machine has no GPU) sits over the view's middle right of
    # the telemetry, and no layer changes it: hidden here, so the pixels compared are the scene's.
    for frame in page.frames:
        if "/viewer/" in frame.url:
            frame.evaluate("() => document.querySelectorAll('.mantine-Notifications-root')"
                           ".forEach((e) => { e.style.display = 'none'; })")
    shot = tmp_path / "follow.png"
    page.screenshot(path=str(shot))
    image = cv2.imread(str(shot))[:, :, ::-1]  # (H, W, 3) RGB
    view = image[60:330, 330:560].astype(np.float32)  # the 3D view between the overlay panels
    assert view.std() > 12.0, "the 3D view looks blank"
    blank = np.array([12, 13, 16], np.float32)  # the empty canvas colour
    assert np.mean(np.abs(view - blank).sum(axis=2) > 60) > 0.5, "most of the view is empty canvas"
    # What fills the view is the splat scene: hiding only that layer changes most of the picture.
    viewer.set_layer("splats", False)
    try:
        wait_view_frames(page, 3)
        page.screenshot(path=str(shot))
        without = cv2.imread(str(shot))[:, :, ::-1][60:330, 330:560].astype(np.float32)
    finally:
        viewer.set_layer("splats", True)
    changed = np.mean(np.abs(view - without).sum(axis=2) > 60)
    assert changed > 0.3, f"hiding the splats changed only {changed:.0%} of the view"
    page.locator("#cam-free").click()
    wait_for(lambda: all(v.mode == "free" for v in viewer.clients().values()), 10, "free camera")


def test_a_console_holding_control_keeps_it_while_visible_and_drops_it_when_hidden(console) -> None:
    page, runtime, _ = console
    leases = runtime.arbiter._leases
    configured_s, leases.timeout_s = leases.timeout_s, 3.0  # the default; this fixture allows stalls
    try:
        # The earlier driving tests leave the lease with this console (a visible console keeps it):
        # the button then reads "Release". Start from a free lease so the click below takes it.
        if page.evaluate("() => window.rf.leaseMine"):
            page.locator("#lease-btn").click()
            wait_for(lambda: runtime.arbiter.lease_holder is None, 20, "the console to release control")
        page.wait_for_function("() => document.querySelector('#lease-btn').textContent === 'Take control'")
        page.locator("#lease-btn").click()
        wait_for(lambda: runtime.arbiter.lease_holder == "console", 20, "the console to take control")
        time.sleep(2 * leases.timeout_s)  # idle, connected and visible: not driving at all
        assert runtime.arbiter.lease_holder == "console", "an idle but visible console lost its lease"
        page.evaluate("""() => { Object.defineProperty(document, 'hidden', {value: true, configurable: true});
                                 document.dispatchEvent(new Event('visibilitychange')); }""")
        wait_for(lambda: runtime.arbiter.lease_holder is None, 2.0, "a hidden console to release its lease")
    finally:
        page.evaluate("() => { delete document.hidden; }")
        leases.timeout_s = configured_s
