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
            "viewer": {"cloud_rate_hz": 3, "camera_rate_hz": 10},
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


def test_holding_w_drives_forward_and_release_stops(console) -> None:
    page, runtime, _ = console
    page.locator("body").click(position={"x": 400, "y": 20})  # focus the console, not a control
    x0, y0, yaw0 = pose(runtime)
    page.keyboard.down("w")
    try:
        wait_for(lambda: math.hypot(pose(runtime)[0] - x0, pose(runtime)[1] - y0) > 0.01, 30, "the robot to move")
    finally:
        page.keyboard.up("w")
    wait_stopped(runtime)
    x1, y1, _ = pose(runtime)
    along = (x1 - x0) * math.cos(yaw0) + (y1 - y0) * math.sin(yaw0)
    across = -(x1 - x0) * math.sin(yaw0) + (y1 - y0) * math.cos(yaw0)
    assert along > 0.01 and abs(across) < 0.3 * along
    time.sleep(0.3)  # stopped means stopped: the pose holds still
    x2, y2, _ = pose(runtime)
    assert math.hypot(x2 - x1, y2 - y1) < 0.003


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
        navigator.getGamepads = () => [{axes: window.__pad.axes,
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
    time.sleep(1.5)  # let the view render the new camera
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
        time.sleep(1.5)
        page.screenshot(path=str(shot))
        without = cv2.imread(str(shot))[:, :, ::-1][60:330, 330:560].astype(np.float32)
    finally:
        viewer.set_layer("splats", True)
    changed = np.mean(np.abs(view - without).sum(axis=2) > 60)
    assert changed > 0.3, f"hiding the splats changed only {changed:.0%} of the view"
    page.locator("#cam-free").click()
    wait_for(lambda: all(v.mode == "free" for v in viewer.clients().values()), 10, "free camera")
