"""The WebXR page (/xr/) in Debian's Chromium with IWER's emulated Meta Quest 3, against a real
server driving the simulator: entering immersive-vr, the splats in the XR framebuffer, driving with
the emulated Touch controller's stick and trigger, every stop condition, the e-stop gesture, the
egocentric view, and the scene download's errors.

One server and one browser for the module, the console tests' light config. Waits poll the
server's own state or the page's, never fixed sleeps where a condition exists.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import os
import pathlib
import time
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from conftest import require
from rf.config import parse_config
from rf.fusion.cloud_packet import decode_cloud, encode_cloud
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer as Served
from support import wait_for
from test_console_browser import (CHROMIUM, CHROMIUM_ARGS, assert_drove_along_heading_then_held,
                                  light_browser_config, pose, wait_stopped)

pytestmark = pytest.mark.browser
REPO = pathlib.Path(__file__).resolve().parent.parent
IWER_BUNDLE = REPO / "web" / "xr" / "dist" / "iwer.js"
XR_BUNDLE = REPO / "web" / "xr" / "dist" / "xr.js"
# IWER's Quest 3, mono (one view fills the canvas, so a screenshot is the XR framebuffer).
INSTALL_IWER = """
    window.__xrDevice = new IWER.XRDevice(IWER.metaQuest3, { stereoEnabled: false });
    window.__xrDevice.installRuntime({ forceInstall: true });
"""
BENIGN = ("GPU stall due to ReadPixels",)
# Where screenshots of the XR framebuffer are kept for people to look at (unset: only tmp_path).
SHOTS = os.environ.get("RF_XR_SHOTS")


def require_xr_page() -> None:
    """Chromium and the built XR bundles (IWER's and the page's), which every XR page test needs."""
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    require("the XR bundles", IWER_BUNDLE.is_file() and XR_BUNDLE.is_file(), "make setup (npm ci, npm run build)")


@pytest.fixture(scope="module")
def served():
    require_xr_page()
    runtime = Runtime(light_browser_config())
    server = Served(runtime, AuthPolicy(None, loopback=True))
    yield server, runtime
    server.close()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


def open_xr_page(browser, url: str, errors: list[str], query: str = ""):
    page = browser.new_page(viewport={"width": 640, "height": 400})
    page.add_init_script(path=str(IWER_BUNDLE))
    page.add_init_script(INSTALL_IWER)
    page.on("console", lambda m: errors.append(f"{m.text} @ {m.location}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url + "/xr/" + query)
    return page


@pytest.fixture(scope="module")
def xr(served, browser):
    server, runtime = served
    errors: list[str] = []
    page = open_xr_page(browser, server.url, errors)
    page.wait_for_function("() => window.rfxr && window.rfxr.scene.status === 'loaded'", timeout=60_000)
    page.wait_for_function("() => window.rfxr.state && window.rfxr.state.link_state === 'connected'", timeout=30_000)
    enter_vr(page)
    yield page, runtime, errors
    page.close()


def enter_vr(page) -> None:
    if not page.evaluate("() => !!window.rfxr.session"):
        # The click's wait for the page to settle can outlast a slow software-WebGL frame: not needed.
        page.locator("#enter-vr").click(no_wait_after=True)
    page.wait_for_function("() => window.rfxr.session && window.rfxr.sessionMode === 'immersive-vr'", timeout=30_000)
    frames = page.evaluate("() => window.rfxr.xrFrames")
    page.wait_for_function(f"() => window.rfxr.xrFrames > {frames + 3}", timeout=30_000)


def controller(page, hand: str, *, stick: tuple[float, float] | None = None, **buttons: float) -> None:
    """Set the emulated Touch controller's thumbstick and button values (trigger, squeeze, x_button)."""
    calls = []
    if stick is not None:
        calls.append(f"c.updateAxes('thumbstick', {stick[0]}, {stick[1]});")
    for name, value in buttons.items():
        calls.append(f"c.updateButtonValue('{name.replace('_', '-')}', {value});")
    page.evaluate("() => { const c = window.__xrDevice.controllers['%s']; %s }" % (hand, " ".join(calls)))


def neutral(page) -> None:
    controller(page, "left", stick=(0, 0), trigger=0, squeeze=0, x_button=0)
    controller(page, "right", stick=(0, 0), trigger=0, squeeze=0)


def reset_as_the_driver(runtime: Runtime) -> None:
    """A test's clean-up: reset the e-stop as the lease holder would (a bare reset is refused while
    the page holds the lease: only the driver resets)."""
    arbiter = runtime.arbiter
    lease = arbiter._leases.current(arbiter._clock())
    arbiter.reset_estop(lease.lease_id if lease is not None else None, "pytest clean-up")


def commanding(runtime: Runtime) -> bool:
    return not runtime.arbiter.state().command.is_zero


def drive_forward(page, runtime: Runtime) -> None:
    """Left trigger held, stick forward, until the arbiter commands forward motion."""
    controller(page, "left", trigger=0)
    page.wait_for_function("() => !window.rfxr.controls.last.trigger", timeout=10_000)  # seen released: armed
    controller(page, "left", stick=(0, -1), trigger=1)
    wait_for(lambda: runtime.arbiter.state().command.linear_mps > 0, 30, "the XR controller to drive")


@contextlib.contextmanager
def driving_forward(page, runtime: Runtime) -> Iterator[None]:
    """Drive forward (`drive_forward`); on leaving, the controllers go neutral and the robot stops."""
    try:
        drive_forward(page, runtime)
        yield
    finally:
        neutral(page)
    wait_stopped(runtime)


def press_trigger_again(page) -> None:
    """Let go of the trigger and press it again (the stick still forward), then give it a second."""
    controller(page, "left", trigger=0)
    page.wait_for_function("() => !window.rfxr.controls.last.trigger", timeout=10_000)
    controller(page, "left", trigger=1)
    page.wait_for_function("() => window.rfxr.controls.last.trigger === 1", timeout=10_000)
    time.sleep(1.0)


def xr_shot(page, path: pathlib.Path, settle_frames: int = 3) -> np.ndarray:
    """(H, W, 3) RGB of the page while the emulated session fills it with the XR framebuffer
    (also kept under $RF_XR_SHOTS by its file name when that is set), `settle_frames` XR frames
    from now. The emulated headset's picture trails the page's state by several frames: a state
    that has just changed needs more than 3 (after 3, the reset gesture's confirm banner was still
    pictured as the hold half a second before it)."""
    frames = page.evaluate("() => window.rfxr.xrFrames")
    page.wait_for_function(f"() => window.rfxr.xrFrames > {frames + settle_frames}", timeout=30_000)
    page.screenshot(path=str(path))
    if SHOTS:
        pathlib.Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(pathlib.Path(SHOTS) / path.name))
    return cv2.imread(str(path))[:, :, ::-1].astype(np.float32)


def banner_text(page) -> str:
    return page.evaluate("() => window.rfxr.headBanner.text")


def wait_banner(page, *parts: str, timeout_ms: int = 15_000) -> str:
    """Wait until the head-locked banner shows every one of `parts`; returns its text."""
    page.wait_for_function("(parts) => parts.every((p) => window.rfxr.headBanner.text.includes(p))",
                           arg=list(parts), timeout=timeout_ms)
    return banner_text(page)


def wait_toast(page, part: str, timeout_ms: int = 15_000) -> None:
    """Wait until the wrist panel has drawn a toast containing `part`."""
    page.wait_for_function("(p) => window.rfxr.hud.lines.some((l) => l.includes(p))", arg=part, timeout=timeout_ms)


def banner_pixels(image: np.ndarray) -> tuple[float, int]:
    """The head-locked banner in an XR screenshot: (fraction of the view in its stop red, white
    text pixels inside the red's bounding box)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    red = (r > 110) & (g < 50) & (b < 50)
    if red.sum() < 50:
        return float(red.mean()), 0
    ys, xs = np.nonzero(red)
    box = image[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    return float(red.mean()), int((box.min(axis=2) > 200).sum())


def show_wrist(page) -> None:
    """Hold the emulated left controller up in front of the face, the wrist panel toward the eyes."""
    page.evaluate("""() => { const d = window.__xrDevice, c = d.controllers.left;
        c.position.set(d.position.x, d.position.y + 0.02, d.position.z - 0.2);
        c.quaternion.set(0.42, 0, 0, 0.906); }""")


def lower_wrist(page) -> None:
    page.evaluate("""() => { const d = window.__xrDevice, c = d.controllers.left;
        c.position.set(d.position.x - 0.25, d.position.y - 0.6, d.position.z - 0.3); c.quaternion.set(0, 0, 0, 1); }""")


def test_enters_immersive_vr_and_the_framebuffer_shows_the_splats(xr, tmp_path) -> None:
    page, runtime, errors = xr
    assert page.evaluate("() => window.rfxr.scene.count") == runtime.scene.count
    page.evaluate("() => window.rfxr.setMode('exo')")
    with_splats = xr_shot(page, tmp_path / "xr_exo.png")
    assert with_splats.std() > 12.0, "the XR view looks blank"
    page.evaluate("() => window.rfxr.setLayer('splats', false)")
    try:
        without = xr_shot(page, tmp_path / "xr_exo_no_splats.png")
    finally:
        page.evaluate("() => window.rfxr.setLayer('splats', true)")
    changed = np.mean(np.abs(with_splats - without).sum(axis=2) > 60)
    assert changed > 0.3, f"hiding the splats changed only {changed:.0%} of the XR view"
    real = [e for e in errors if not any(b in e for b in BENIGN)]
    assert real == []


def test_live_points_reach_the_page(xr) -> None:
    page, runtime, _ = xr
    page.wait_for_function("() => window.rfxr.live.messages >= 2 && window.rfxr.live.points > 0", timeout=30_000)
    assert page.evaluate("() => window.rfxr.live.error") is None


def test_the_page_decodes_the_live_cloud_as_the_server_encoded_it(xr) -> None:
    """The JavaScript decoder (deltas, planes, RGB565) against rf.fusion.cloud_packet's, on the
    very messages the page received (read off its websocket), and on a deflated one; the server
    declines the websocket's own permessage-deflate, which Chromium offers."""
    page, _, _ = xr
    received: dict[int, bytes] = {}  # seq → message
    extensions: list[str] = []
    cdp = page.context.new_cdp_session(page)
    cdp.send("Network.enable")
    cdp.on("Network.webSocketHandshakeResponseReceived", lambda e: extensions.append(
        {k.lower(): v for k, v in e["response"]["headers"].items()}.get("sec-websocket-extensions", "")))

    def on_socket(ws) -> None:
        if "/api/v1/live/points" in ws.url:
            ws.on("framereceived", lambda payload: isinstance(payload, bytes) and received.update(
                {decode_cloud(payload)[3]: payload}))

    page.on("websocket", on_socket)
    try:
        page.evaluate("() => window.rfxr.livePoints.ws.close()")  # it reconnects, now watched
        wait_for(lambda: page.evaluate("() => window.rfxr.live.lastSeq") in received, 30, "a watched cloud decoded")
    finally:
        page.remove_listener("websocket", on_socket)
        cdp.detach()
    assert extensions and not any("permessage-deflate" in e for e in extensions), extensions
    shown = page.evaluate("""() => {
        const s = window.rfxr.live, lp = window.rfxr.livePoints;
        return {seq: s.lastSeq, p: Array.from(lp.positions.subarray(0, 3 * s.points)),
                c: Array.from(lp.colors.subarray(0, 3 * s.points))};
    }""")
    points, colors, _, _ = decode_cloud(received[shown["seq"]])
    assert len(points) > 100
    np.testing.assert_allclose(np.array(shown["p"], np.float32).reshape(-1, 3), points, atol=1e-6)
    np.testing.assert_array_equal(np.array(shown["c"], np.uint8).reshape(-1, 3), colors)

    # A remote page's messages come deflated (this one is on loopback): the same cloud, deflated
    # here, through the page's own receive path (DecompressionStream), shows the same points.
    deflated = encode_cloud(points, colors, 1.0, 1, deflate_level=1)
    inflated = page.evaluate("""async (b64) => {
        const lp = window.rfxr.livePoints, s = window.rfxr.live;
        lp.receive(Uint8Array.from(atob(b64), (c) => c.charCodeAt(0)).buffer);
        await lp.inflating;  // read in the same task: no socket message in between
        return {error: s.error, bytes: s.bytes, p: Array.from(lp.positions.subarray(0, 3 * s.points)),
                c: Array.from(lp.colors.subarray(0, 3 * s.points))};
    }""", base64.b64encode(deflated).decode())
    assert inflated["error"] is None and inflated["bytes"] == len(deflated)
    np.testing.assert_allclose(np.array(inflated["p"], np.float32).reshape(-1, 3), points, atol=1e-6)
    np.testing.assert_array_equal(np.array(inflated["c"], np.uint8).reshape(-1, 3), colors)


def test_trigger_and_stick_drive_along_heading_and_release_stops(xr) -> None:
    page, runtime, _ = xr
    neutral(page)
    wait_stopped(runtime)
    x0, y0, yaw0 = pose(runtime)
    try:
        drive_forward(page, runtime)
        wait_for(lambda: math.hypot(pose(runtime)[0] - x0, pose(runtime)[1] - y0) > 0.01, 30, "the robot to move")
        assert runtime.arbiter.state().command.angular_rps == pytest.approx(0.0, abs=1e-6)
        released = time.monotonic()
        controller(page, "left", trigger=0)
        wait_stopped(runtime, timeout_s=5.0)
        # The page sends its stop on the next XR frame; the server's watchdog would zero it by 300 ms.
        assert time.monotonic() - released < runtime.config.teleop.watchdog_s + 0.5
    finally:
        neutral(page)
    assert_drove_along_heading_then_held(runtime, x0, y0, yaw0)


def test_stick_right_with_trigger_turns_clockwise(xr) -> None:
    page, runtime, _ = xr
    neutral(page)
    wait_stopped(runtime)
    _, _, yaw0 = pose(runtime)
    try:
        controller(page, "left", trigger=0)
        page.wait_for_function("() => !window.rfxr.controls.last.trigger", timeout=10_000)
        controller(page, "left", stick=(1, 0), trigger=1)
        wait_for(lambda: runtime.arbiter.state().command.angular_rps < 0, 30, "the XR controller to turn")
        assert runtime.arbiter.state().command.linear_mps == pytest.approx(0.0, abs=1e-6)
        wait_for(lambda: math.remainder(pose(runtime)[2] - yaw0, math.tau) < -0.02, 30, "the robot to turn clockwise")
    finally:
        neutral(page)
    wait_stopped(runtime)


def test_stick_without_trigger_moves_the_viewer_not_the_robot(xr) -> None:
    page, runtime, _ = xr
    page.evaluate("() => window.rfxr.setMode('exo')")
    neutral(page)
    wait_stopped(runtime)
    x0, y0, _ = pose(runtime)
    head0 = np.array(page.evaluate("() => window.rfxr.headWorld()"))
    try:
        controller(page, "left", stick=(0, -1))
        page.wait_for_function("""(h0) => { const h = window.rfxr.headWorld();
                                            return Math.hypot(h[0] - h0[0], h[1] - h0[1]) > 0.2; }""",
                               arg=head0.tolist(), timeout=30_000)
        assert not commanding(runtime)
    finally:
        neutral(page)
    x1, y1, _ = pose(runtime)
    assert math.hypot(x1 - x0, y1 - y0) < 0.003
    assert runtime.arbiter.state().lease_holder is None or not commanding(runtime)


def test_ending_the_session_stops_the_robot(xr) -> None:
    page, runtime, _ = xr
    try:
        drive_forward(page, runtime)
        page.evaluate("() => window.rfxr.endSession()")
        wait_stopped(runtime, timeout_s=2.0)
        page.wait_for_function("() => !window.rfxr.session", timeout=10_000)
    finally:
        neutral(page)
        enter_vr(page)
    time.sleep(1.0)
    assert not commanding(runtime), "the stick still held after re-entering resumed driving without a new trigger press"


def test_a_hidden_session_stops_the_robot(xr) -> None:
    page, runtime, _ = xr
    with driving_forward(page, runtime):
        try:
            page.evaluate("() => window.__xrDevice.updateVisibilityState('visible-blurred')")
            wait_stopped(runtime, timeout_s=2.0)
            # IWER, as the spec asks, withholds the controllers while the session is not visible.
            time.sleep(1.0)
            assert not commanding(runtime), "driving resumed while the session was not visible"
        finally:
            page.evaluate("() => window.__xrDevice.updateVisibilityState('visible')")


def test_a_hidden_page_stops_the_robot(xr) -> None:
    page, runtime, _ = xr
    with driving_forward(page, runtime):
        try:
            page.evaluate("""() => { Object.defineProperty(document, 'hidden', {value: true, configurable: true});
                                     document.dispatchEvent(new Event('visibilitychange')); }""")
            wait_stopped(runtime, timeout_s=2.0)
            press_trigger_again(page)
            assert not commanding(runtime), "driving resumed while the page was hidden"
        finally:
            page.evaluate("() => { delete document.hidden; }")


def test_a_dropped_connection_stops_and_a_held_trigger_does_not_resume(xr) -> None:
    page, runtime, _ = xr
    with driving_forward(page, runtime):
        page.evaluate("() => window.rfxr.teleop.reconnect()")
        wait_stopped(runtime, timeout_s=2.0)
        # Inside VR, the head-locked banner says so while the server is out of reach.
        page.wait_for_function("() => window.rfxr.headBanner.text.startsWith('NO CONNECTION TO THE SERVER')", timeout=10_000)
        page.wait_for_function("() => window.rfxr.teleop.online && window.rfxr.state", timeout=10_000)
        time.sleep(1.5)  # reconnected, stick forward, trigger still held
        assert not commanding(runtime), "a trigger held through the dropped connection resumed driving"


def test_both_grips_latch_the_estop_and_one_grip_does_not(xr) -> None:
    page, runtime, _ = xr
    try:
        controller(page, "left", squeeze=1)
        time.sleep(1.0)
        assert not runtime.arbiter.state().estop, "one grip alone latched the e-stop"
        drive_forward(page, runtime)
        controller(page, "right", squeeze=1)
        wait_for(lambda: runtime.arbiter.state().estop, 10, "the e-stop to latch")
        wait_stopped(runtime, timeout_s=2.0)
        page.wait_for_function("() => window.rfxr.hud.lines.some((l) => l.startsWith('E-STOP'))", timeout=10_000)
    finally:
        neutral(page)
        # The reset is the driver's: sent from the page's own teleop socket, which holds the lease.
        page.evaluate("() => window.rfxr.teleop.resetEstop()")
        wait_for(lambda: not runtime.arbiter.state().estop, 10, "the e-stop reset")


def test_x_button_switches_to_egocentric_behind_the_twin(xr, tmp_path) -> None:
    page, runtime, _ = xr
    page.evaluate("() => window.rfxr.setMode('exo')")
    try:
        controller(page, "left", x_button=1)
        page.wait_for_function("() => window.rfxr.mode === 'ego'", timeout=10_000)
        controller(page, "left", x_button=0)
        follow = runtime.config.viewer.follow

        def behind() -> bool:
            x, y, yaw = pose(runtime)
            head = np.array(page.evaluate("() => window.rfxr.headWorld()"))
            heading = np.array([math.cos(yaw), math.sin(yaw)])
            back = float((head[:2] - np.array([x, y])) @ heading)
            side = float((head[:2] - np.array([x, y])) @ np.array([-heading[1], heading[0]]))
            return abs(back + follow.back_m) < 0.05 and abs(side) < 0.05 and abs(head[2] - follow.up_m) < 0.05

        wait_for(behind, 20, "the egocentric head to sit behind and above the twin")
        ego = xr_shot(page, tmp_path / "xr_ego.png")
        assert ego.std() > 12.0
    finally:
        controller(page, "left", x_button=1)
        page.wait_for_function("() => window.rfxr.mode === 'exo'", timeout=10_000)
        neutral(page)


@pytest.mark.parametrize("case", ["missing", "truncated"])
def test_a_missing_or_truncated_scene_is_an_error_on_the_page(served, browser, case) -> None:
    server, runtime = served
    errors: list[str] = []
    real = runtime.scene
    from rf.scene.spz_writer import encode_spz

    def fulfil(route) -> None:
        if case == "missing":
            route.fulfill(status=404, content_type="application/json", body='{"detail": "this server has no 3DGS scene"}')
        else:
            data = encode_spz(real)
            route.fulfill(status=200, content_type="application/octet-stream", body=data[: len(data) // 2])

    page = browser.new_page(viewport={"width": 640, "height": 400})
    try:
        page.route("**/api/v1/scene.spz", fulfil)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url + "/xr/")
        page.wait_for_function("() => window.rfxr && window.rfxr.scene.status === 'error'", timeout=30_000)
        message = page.locator("#status").inner_text()
        assert ("no scene: 404" in message) if case == "missing" else ("truncated" in message)
        assert page.locator("#status").is_visible()
    finally:
        page.close()


# ------------------------------------------------------------------ reasons in view (issue 25, 1)

def test_a_latched_estop_shows_its_reason_and_how_to_clear_it_in_the_headset(xr, tmp_path) -> None:
    page, runtime, _ = xr
    neutral(page)
    page.evaluate("() => window.rfxr.setMode('exo')")
    clear = xr_shot(page, tmp_path / "xr_no_banner.png")
    try:
        runtime.arbiter.estop("test: bumper pressed")
        text = wait_banner(page, "E-STOP LATCHED", "test: bumper pressed", "hold B 2 s, then press A")
        assert text.startswith("E-STOP LATCHED")
        page.wait_for_function("() => window.rfxr.hud.lines.includes('E-STOP: test: bumper pressed')", timeout=10_000)
        # The trigger now: the server's refusal comes back as a toast on the wrist.
        controller(page, "left", trigger=0)
        page.wait_for_function("() => !window.rfxr.controls.last.trigger", timeout=10_000)
        controller(page, "left", stick=(0, -1), trigger=1)
        show_wrist(page)
        wait_toast(page, "e-stop is latched (test: bumper pressed)")
        assert not commanding(runtime)
        shot = xr_shot(page, tmp_path / "xr_refusal_estop.png")
        red, white = banner_pixels(shot)
        red0, _ = banner_pixels(clear)
        assert red > red0 + 0.01 and white > 200, f"the banner is not drawn in the XR view (red {red:.3f}, text {white} px)"
    finally:
        neutral(page)
        lower_wrist(page)
        reset_as_the_driver(runtime)
    page.wait_for_function("() => !window.rfxr.headBanner.text", timeout=10_000)
    red, _ = banner_pixels(xr_shot(page, tmp_path / "xr_banner_gone.png"))
    assert red < 0.005, "the banner stayed after the e-stop was reset"


def test_a_lease_held_by_another_is_shown_when_the_trigger_is_pressed(xr, tmp_path) -> None:
    page, runtime, _ = xr
    neutral(page)
    wait_stopped(runtime)
    lease = None
    try:
        page.evaluate("() => window.rfxr.teleop.reconnect()")  # gives up any lease this page holds
        page.wait_for_function("() => window.rfxr.teleop.online && window.rfxr.state", timeout=10_000)
        lease = runtime.arbiter.acquire_lease("console")
        controller(page, "left", stick=(0, -1), trigger=1)
        text = wait_banner(page, "console")
        assert text.startswith("INPUT REFUSED") or text.startswith("LEASE HELD BY console"), text
        wait_toast(page, "the drive lease is held by 'console'")
        page.wait_for_function("() => window.rfxr.hud.lines.some((l) => l.startsWith('lease console'))", timeout=10_000)
        assert not commanding(runtime)
        runtime.arbiter.touch_lease(lease.lease_id)  # the console is still there (a lapsed lease is the headset's to take)
        show_wrist(page)
        xr_shot(page, tmp_path / "xr_refusal_lease.png")
    finally:
        neutral(page)
        lower_wrist(page)
        if lease is not None:
            runtime.arbiter.release_lease(lease.lease_id)


def test_a_robot_link_down_is_shown_in_the_headset(xr, tmp_path) -> None:
    from rf.links.base import LinkState

    page, runtime, _ = xr
    neutral(page)
    try:
        runtime.link._set_status(LinkState.DISCONNECTED, "test: USB cable pulled")
        wait_banner(page, "ROBOT LINK DISCONNECTED", "test: USB cable pulled", "the robot is stopped")
        page.wait_for_function("() => window.rfxr.hud.lines.some((l) => l.startsWith('link disconnected'))", timeout=10_000)
        xr_shot(page, tmp_path / "xr_refusal_link_down.png")
    finally:
        runtime.link._set_status(LinkState.CONNECTED, "simulator")
    page.wait_for_function("() => !window.rfxr.headBanner.text.startsWith('ROBOT LINK')", timeout=10_000)


def test_input_the_server_calls_late_is_shown_as_refused(xr, monkeypatch, tmp_path) -> None:
    from server.routes import teleop_ws

    page, runtime, _ = xr
    neutral(page)
    wait_stopped(runtime)
    monkeypatch.setattr(teleop_ws.TransitDelay, "delay_ms", lambda self, client_ms, received_s: 1234.0)
    try:
        drive_attempt = "() => window.rfxr.controls.last.trigger === 1"
        controller(page, "left", trigger=0)
        page.wait_for_function("() => !window.rfxr.controls.last.trigger", timeout=10_000)
        controller(page, "left", stick=(0, -1), trigger=1)
        page.wait_for_function(drive_attempt, timeout=10_000)
        text = wait_banner(page, "INPUT REFUSED", "input arrived 1234 ms late")
        assert "watchdog" in text
        wait_toast(page, "input arrived 1234 ms late")
        xr_shot(page, tmp_path / "xr_refusal_late.png")
        assert not commanding(runtime)
    finally:
        neutral(page)


def test_a_missing_token_is_shown_as_the_reason_driving_is_refused(served, xr, tmp_path) -> None:
    server, _ = served
    page, runtime, _ = xr
    app = server.server.config.app
    open_policy = app.state.auth
    neutral(page)
    try:
        app.state.auth = AuthPolicy("a-token-this-page-does-not-have", loopback=True)
        page.evaluate("() => window.rfxr.teleop.reconnect()")  # the new connection is checked against it
        page.wait_for_function("() => !window.rfxr.teleop.online", timeout=10_000)
        # Without the token the socket takes stop and e-stop only, and sends no telemetry.
        page.wait_for_function("() => window.rfxr.teleop.online", timeout=10_000)
        controller(page, "left", stick=(0, -1), trigger=1)
        wait_banner(page, "TOKEN REQUIRED", "a valid token is required", "/xr/?token=")
        wait_toast(page, "a valid token is required")
        xr_shot(page, tmp_path / "xr_refusal_token.png")
        assert not commanding(runtime)
    finally:
        neutral(page)
        app.state.auth = open_policy
        page.evaluate("() => window.rfxr.teleop.reconnect()")
        page.wait_for_function("() => window.rfxr.teleop.online && window.rfxr.state", timeout=10_000)


def test_a_failed_session_start_is_shown_on_the_page(xr) -> None:
    page, _, _ = xr
    page.evaluate("() => window.rfxr.endSession()")
    page.wait_for_function("() => !window.rfxr.session", timeout=10_000)
    try:
        page.evaluate("""() => { window.__requestSession = navigator.xr.requestSession;
            navigator.xr.requestSession = () => Promise.reject(new DOMException('the headset is in use by another app', 'InvalidStateError')); }""")
        page.locator("#enter-vr").click()
        page.wait_for_function("() => document.getElementById('status').textContent.includes('immersive-vr failed')", timeout=10_000)
        assert "the headset is in use by another app" in page.locator("#status").inner_text()
        assert page.locator("#status").is_visible()
    finally:
        page.evaluate("() => { navigator.xr.requestSession = window.__requestSession; document.getElementById('status').hidden = true; }")
        enter_vr(page)
    # It was a toast too, which the wrist panel shows for 6 s (re-entering can take longer here).
    assert page.evaluate("() => window.rfxr.toasts.all.some((t) => t.text.includes('the headset is in use by another app'))")


# ------------------------------------------------------------- the server's view state (issue 25, 2)

def test_the_consoles_layer_switches_reach_the_xr_framebuffer(served, xr, tmp_path) -> None:
    server, _ = served
    page, runtime, _ = xr
    neutral(page)
    page.evaluate("() => window.rfxr.setMode('exo')")
    with_splats = xr_shot(page, tmp_path / "xr_layer_sync_splats_on.png")
    try:
        assert server.http.put("/api/v1/view", json={"layers": {"splats": False}}).status_code == 200
        page.wait_for_function("() => window.rfxr.state.layers.splats === false && !window.rfxr.shown().splats", timeout=10_000)
        without = xr_shot(page, tmp_path / "xr_layer_sync_splats_off.png")
        changed = np.mean(np.abs(with_splats - without).sum(axis=2) > 60)
        assert changed > 0.3, f"the console hiding the splats changed only {changed:.0%} of the XR view"
        assert server.http.put("/api/v1/view", json={"layers": {"twin": False, "live": False}, "point_size_m": 0.031}).status_code == 200
        page.wait_for_function("""() => { const s = window.rfxr.shown();
            return !s.twin && !s.live && window.rfxr.livePoints.material.size === 0.031; }""", timeout=10_000)
    finally:
        server.http.put("/api/v1/view", json={"layers": {"splats": True, "twin": True, "live": True}, "point_size_m": 0.015})
    page.wait_for_function("() => { const s = window.rfxr.shown(); return s.splats && s.twin && s.live; }", timeout=10_000)
    back = xr_shot(page, tmp_path / "xr_layer_sync_splats_back.png")
    assert np.mean(np.abs(with_splats - back).sum(axis=2) > 60) < 0.15


def test_the_pages_own_layer_switch_hides_splats_that_load_after_it(served, browser) -> None:
    server, _ = served
    errors: list[str] = []
    page = browser.new_page(viewport={"width": 320, "height": 200})

    def slow_scene(route) -> None:
        time.sleep(2.0)  # the switch comes while the scene is still on its way
        route.continue_()

    try:
        page.route("**/api/v1/scene.spz", slow_scene)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url + "/xr/")
        page.wait_for_function("() => window.rfxr && window.rfxr.setLayer && window.rfxr.scene.status === 'loading'", timeout=30_000)
        page.evaluate("() => window.rfxr.setLayer('splats', false)")
        page.wait_for_function("() => window.rfxr.scene.status === 'loaded'", timeout=60_000)
        frames = page.evaluate("() => window.rfxr.frames")
        page.wait_for_function(f"() => window.rfxr.frames > {frames + 2}", timeout=30_000)
        assert page.evaluate("() => window.rfxr.shown().splats") is False
        page.evaluate("() => window.rfxr.setLayer('splats', true)")
        page.wait_for_function("() => window.rfxr.shown().splats", timeout=10_000)
        assert errors == []
    finally:
        page.close()


def test_a_study_camera_lock_holds_the_headsets_mode_and_shows_the_study_line(served, xr) -> None:
    server, _ = served
    page, _, _ = xr
    shared = server.server.config.app.state.shared_state
    latest = shared.latest
    study = {"participant": 3, "condition": "ego-live", "phase": "running", "route": "A", "goal_index": 1,
             "goals_total": 4, "trial_id": "p3-t2", "practice": False}
    page.evaluate("() => window.rfxr.setMode('exo')")
    page.wait_for_function("() => window.rfxr.mode === 'exo'", timeout=10_000)
    try:
        # A study's lock and HUD line in the real state stream (as server.study puts them there).
        shared.latest = lambda: {**latest(), "camera_lock": "follow", "study": study}
        page.wait_for_function("() => window.rfxr.mode === 'ego'", timeout=10_000)
        assert page.evaluate("() => window.rfxr.setMode('exo')") is False
        assert page.evaluate("() => window.rfxr.mode") == "ego"
        wait_toast(page, "camera locked to follow by the study's condition")
        page.wait_for_function("() => window.rfxr.hud.lines.includes('study: P3 · ego-live · running · route A goal 2/4')", timeout=10_000)
        page.wait_for_function("() => window.rfxr.hud.lines.some((l) => l.includes('egocentric (locked)'))", timeout=10_000)
    finally:
        shared.latest = latest
    page.wait_for_function("() => window.rfxr.state && window.rfxr.state.camera_lock === null", timeout=10_000)
    # No lock in the telemetry, and no study: PUT /api/v1/xr/mode allows it.
    assert page.evaluate("() => window.rfxr.setMode('exo')") is True
    page.wait_for_function("() => !window.rfxr.hud.lines.some((l) => l.startsWith('study:'))", timeout=10_000)


def test_a_mode_switch_asks_the_server_and_stays_put_on_409(xr) -> None:
    page, _, _ = xr
    asked: list[str] = []
    answer = {"status": 409}

    def mode_route(route) -> None:
        asked.append(route.request.post_data or "")
        if answer["status"] == 409:
            route.fulfill(status=409, content_type="application/json",
                          body='{"detail": "trial p3-t2 runs condition ego-live: the camera is locked to follow"}')
        else:
            route.fulfill(status=200, content_type="application/json", body='{"detail": "ok"}')

    page.evaluate("() => window.rfxr.setMode('ego')")
    page.wait_for_function("() => window.rfxr.mode === 'ego'", timeout=10_000)
    page.route("**/api/v1/xr/mode", mode_route)
    try:
        assert page.evaluate("() => window.rfxr.setMode('exo')") is False
        assert page.evaluate("() => window.rfxr.mode") == "ego"
        wait_toast(page, "the camera is locked to follow")
        assert json.loads(asked[-1]) == {"mode": "free"}
        answer["status"] = 200
        assert page.evaluate("() => window.rfxr.setMode('exo')") is True
        assert page.evaluate("() => window.rfxr.mode") == "exo"
    finally:
        page.unroute("**/api/v1/xr/mode")


# ------------------------------------------------------------ driving off the frame clock (issue 25, 3)

def test_a_stalled_renderer_drops_no_input_as_late_and_release_stops_within_the_watchdog(xr, monkeypatch) -> None:
    from server.routes import teleop_ws

    page, runtime, _ = xr
    page.evaluate("() => window.rfxr.setMode('exo')")
    neutral(page)
    wait_stopped(runtime)
    delays_ms: list[float] = []
    real_delay = teleop_ws.TransitDelay.delay_ms

    def recorded(self, client_time_ms, received_s):
        delay = real_delay(self, client_time_ms, received_s)
        delays_ms.append(delay)
        return delay

    monkeypatch.setattr(teleop_ws.TransitDelay, "delay_ms", recorded)
    arbiter = runtime.arbiter
    inputs: list[tuple[float, bool]] = []  # (monotonic s, deadman) of every joystick input the arbiter took
    stops: list[float] = []
    real_set, real_stop = arbiter.set_joystick, arbiter.stop

    def set_joystick(*args, **kwargs):
        inputs.append((time.monotonic(), bool(args[3] if len(args) > 3 else kwargs["deadman"])))
        return real_set(*args, **kwargs)

    def stop():
        stops.append(time.monotonic())
        return real_stop()

    monkeypatch.setattr(arbiter, "set_joystick", set_joystick)
    monkeypatch.setattr(arbiter, "stop", stop)
    # The renderer takes 0.5 s a frame (software WebGL on a huge scene, a GC pause, a slow GPU).
    page.evaluate("""() => { const r = window.rfxr.renderer, render = r.render.bind(r);
        window.__render = r.render;
        r.render = (s, c) => { const t = performance.now(); while (performance.now() - t < 500); render(s, c); }; }""")
    try:
        x0, y0, _ = pose(runtime)
        drive_forward(page, runtime)
        held_from = time.monotonic()
        time.sleep(4.0)
        held_to = time.monotonic()
        moved = math.hypot(pose(runtime)[0] - x0, pose(runtime)[1] - y0)
        controller(page, "left", trigger=0)
        released = time.monotonic()
        page.wait_for_function("() => !window.rfxr.controls.last.trigger", timeout=10_000)
        wait_stopped(runtime, timeout_s=5.0)
        last_drive = max(t for t, d in inputs if d)
    finally:
        page.evaluate("() => { window.rfxr.renderer.render = window.__render; }")
        neutral(page)
    driving = [t for t, d in inputs if d and held_from <= t <= held_to]
    # Sent from the worker at 30 Hz while the last sample is under 250 ms old: half of each 0.5 s
    # frame, so ~30 in 4 s. Riding the frame clock, it would be one a frame (8).
    assert len(driving) >= 20, f"{len(driving)} drive inputs in 4 s of a stalled renderer"
    assert max(delays_ms) < arbiter.config.watchdog_s * 1e3, f"an input arrived {max(delays_ms):.0f} ms late"
    assert moved > 0.005, "the robot did not move while the trigger was held"
    # No drive input after the release, beyond what was in flight, and a stop within the watchdog.
    zero_at = min([t for t in stops if t >= last_drive] + [t for t, d in inputs if not d and t >= last_drive])
    assert last_drive - released < 0.1, f"driving went on {last_drive - released:.2f} s after the release"
    assert zero_at - released < arbiter.config.watchdog_s, f"stopped {zero_at - released:.2f} s after the release"


# ------------------------------------------------------------ e-stop reset in the headset (issue 25, 4)

def _server_resets_over_the_socket(served) -> bool:
    """Whether this server answers {"type": "estop_reset"} on the teleop socket itself (contract 1:
    i20safety's handler); asked while no e-stop is latched, so the answer changes nothing."""
    from websockets.sync.client import connect  # the sync client: Playwright's loop runs on this thread

    with connect(served.ws_url) as ws:
        ws.send(json.dumps({"type": "estop_reset"}))
        while True:
            reply = json.loads(ws.recv(timeout=10))
            if reply["type"] != "state":
                return reply["type"] == "estop_reset"


@pytest.fixture
def estop_reset_messages(served, monkeypatch) -> list[str]:
    """The estop_reset messages the teleop socket receives. Where the server has no handler of
    its own yet, a minimal one after contract 1 stands in: the lease holder's socket (or any
    authorised one when no lease is held) resets and gets {"type": "estop_reset", "ok": ...}."""
    import asyncio

    from server.routes import teleop_ws

    server, _ = served
    received: list[str] = []
    native = _server_resets_over_the_socket(server)
    real_handle = teleop_ws._Session.handle

    async def handle(self, text: str, received_s: float) -> None:
        raw = json.loads(text) if text.startswith("{") else None
        if isinstance(raw, dict) and raw.get("type") == "estop_reset":
            received.append(text)
            if not native:
                arbiter = self.runtime.arbiter
                if not self.authorised:
                    await self.send({"type": "estop_reset", "ok": False, "error": "a valid ?token= is required"})
                elif arbiter.lease_holder is not None and not arbiter.holds_lease(self.lease_id):
                    await self.send({"type": "estop_reset", "ok": False,
                                     "error": f"the drive lease is held by {arbiter.lease_holder!r}"})
                else:
                    await asyncio.to_thread(arbiter.reset_estop)
                    await self.send({"type": "estop_reset", "ok": True})
                return
        await real_handle(self, text, received_s)

    monkeypatch.setattr(teleop_ws._Session, "handle", handle)
    return received


def hold(page, hand: str, button: str, seconds: float) -> None:
    controller(page, hand, **{button: 1})
    time.sleep(seconds)
    controller(page, hand, **{button: 0})


def test_the_estop_is_reset_in_the_headset_by_holding_b_then_pressing_a(xr, estop_reset_messages, tmp_path) -> None:
    page, runtime, _ = xr
    neutral(page)
    try:
        runtime.arbiter.estop("test: reset gesture")
        wait_banner(page, "E-STOP LATCHED", "hold B 2 s, then press A")
        hold(page, "right", "a_button", 0.5)  # A alone: nothing
        hold(page, "right", "b_button", 1.0)  # B let go before 2 s: nothing
        hold(page, "right", "a_button", 0.5)
        time.sleep(0.5)
        assert estop_reset_messages == [] and runtime.arbiter.state().estop
        # B for 2 s, then the trigger instead of A: cancelled, so A pressed right after does nothing
        # (without the cancel it would still be inside the RESET_CONFIRM_MS window).
        controller(page, "right", b_button=1)
        wait_banner(page, "RESET E-STOP?", "press A to confirm", timeout_ms=10_000)
        # The picture is taken here, not in the confirm that resets below: on a loaded machine a
        # screenshot of software WebGL can outlast RESET_CONFIRM_MS, and the A after it would miss.
        xr_shot(page, tmp_path / "xr_estop_reset_confirm.png", settle_frames=15)
        controller(page, "right", b_button=0)
        controller(page, "left", trigger=1)
        hold(page, "right", "a_button", 0.5)
        page.wait_for_function("() => window.rfxr.headBanner.text.startsWith('E-STOP LATCHED')", timeout=10_000)
        controller(page, "left", trigger=0)
        assert estop_reset_messages == [] and runtime.arbiter.state().estop
        # B for 2 s, then A: reset; the stick forward and the trigger held through it.
        controller(page, "left", stick=(0, -1), trigger=1)
        controller(page, "right", b_button=1)
        wait_banner(page, "RESET E-STOP?", "press A to confirm", timeout_ms=10_000)
        controller(page, "right", b_button=0)
        hold(page, "right", "a_button", 1.0)
        wait_for(lambda: not runtime.arbiter.state().estop, 10, "the e-stop to be reset from the headset")
        assert [json.loads(m) for m in estop_reset_messages] == [{"type": "estop_reset"}]
        wait_toast(page, "e-stop reset: release the trigger, then press it to drive")
        time.sleep(1.0)
        assert not commanding(runtime), "the trigger held through the reset drove the robot"
        press_trigger_again(page)  # released and pressed again: now it drives
        wait_for(lambda: runtime.arbiter.state().command.linear_mps > 0, 20, "driving after the reset")
    finally:
        neutral(page)
        reset_as_the_driver(runtime)
    wait_stopped(runtime)


def test_a_refused_reset_is_shown_in_the_headset(xr, estop_reset_messages) -> None:
    page, runtime, _ = xr
    neutral(page)
    lease = None
    try:
        page.evaluate("() => window.rfxr.teleop.reconnect()")  # gives up any lease this page holds
        page.wait_for_function("() => !window.rfxr.teleop.online", timeout=10_000)
        page.wait_for_function("() => window.rfxr.teleop.online && window.rfxr.state", timeout=10_000)
        lease = runtime.arbiter.acquire_lease("console")
        runtime.arbiter.estop("test: refused reset")
        controller(page, "right", b_button=1)
        wait_banner(page, "RESET E-STOP?", timeout_ms=10_000)
        controller(page, "right", b_button=0)
        hold(page, "right", "a_button", 1.0)
        wait_toast(page, "e-stop reset refused: ")
        assert runtime.arbiter.state().estop and len(estop_reset_messages) == 1
    finally:
        neutral(page)
        if lease is not None:
            runtime.arbiter.release_lease(lease.lease_id)
        reset_as_the_driver(runtime)


# ------------------------------------------------------------ Enter VR / AR and the resize (issue 25, 5, 7)

def test_enter_vr_is_offered_only_where_a_session_is_supported_with_the_reason_otherwise(served, browser, xr) -> None:
    server, _ = served
    page, _, _ = xr
    page.evaluate("() => window.rfxr.endSession()")
    page.wait_for_function("() => !window.rfxr.session", timeout=10_000)
    try:
        assert page.locator("#enter-vr").is_visible() and page.locator("#enter-vr").inner_text() == "Enter VR"
        assert not page.locator("#no-xr").is_visible()
    finally:
        enter_vr(page)
    assert page.locator("#enter-vr").inner_text() == "Exit VR"
    plain = browser.new_page(viewport={"width": 640, "height": 400})  # Chromium's own WebXR, no headset
    try:
        plain.goto(server.url + "/xr/")
        plain.wait_for_function("() => window.rfxr && window.rfxr.support['immersive-vr'] === false", timeout=30_000)
        assert not plain.locator("#enter-vr").is_visible() and not plain.locator("#enter-ar").is_visible()
        reason = plain.locator("#no-xr")
        assert reason.is_visible() and "no headset" in reason.inner_text()
    finally:
        plain.close()


def test_entering_vr_and_resizing_the_window_do_not_warn(xr) -> None:
    page, _, _ = xr
    warnings: list[str] = []

    def on_console(m) -> None:
        if m.type in ("warning", "error"):
            warnings.append(m.text)

    page.on("console", on_console)
    try:
        page.evaluate("() => window.rfxr.endSession()")
        page.wait_for_function("() => !window.rfxr.session", timeout=10_000)
        enter_vr(page)
        page.set_viewport_size({"width": 600, "height": 380})
        page.set_viewport_size({"width": 640, "height": 400})
        enter_vr(page)  # a few more frames
    finally:
        page.remove_listener("console", on_console)
    assert not [w for w in warnings if "change size" in w], warnings


# ------------------------------------------------------------ facility-size scenes (issue 25, 8)

@pytest.mark.timeout(400)  # the LoD tree is built in the page, on software WebGL
def test_a_scene_above_the_lod_threshold_is_drawn_under_the_devices_splat_budget(browser, tmp_path) -> None:
    config = light_browser_config().model_dump(mode="json")
    config["scene"] = {"maze": {"n_gaussians": 40_000, "seed": 0}}
    config["xr"] = {"lod_above_gaussians": 20_000, "splat_budget_vr": 10_000, "splat_budget_flat": 30_000}
    runtime = Runtime(parse_config(config, REPO / "configs"), with_viewer=False)
    server = Served(runtime, AuthPolicy(None, loopback=True))
    errors: list[str] = []
    try:
        page = open_xr_page(browser, server.url, errors)
        page.wait_for_function("() => window.rfxr && window.rfxr.scene.status === 'loaded'", timeout=120_000)
        assert page.evaluate("() => window.rfxr.scene.lod") is True
        assert page.evaluate("() => [window.rfxr.spark.lodSplatCount, window.rfxr.spark.coneFov0]") == [30_000, 0]
        page.wait_for_function("() => window.rfxr.splatsDrawn() > 0", timeout=60_000)
        flat = page.evaluate("() => window.rfxr.splatsDrawn()")
        assert 0 < flat <= 30_000 * 1.05
        enter_vr(page)
        assert page.evaluate("() => [window.rfxr.spark.lodSplatCount, window.rfxr.spark.coneFov0]") == [10_000, 70]
        page.wait_for_function("() => window.rfxr.splatsDrawn() > 0 && window.rfxr.splatsDrawn() <= 10500", timeout=60_000)
        assert xr_shot(page, tmp_path / "xr_lod_budget.png").std() > 12.0, "the LoD scene looks blank"
        page.close()
    finally:
        server.close()
    assert [e for e in errors if not any(b in e for b in BENIGN)] == []
