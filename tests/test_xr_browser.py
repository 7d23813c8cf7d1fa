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
import math
import os
import pathlib
import time
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from conftest import require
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


@pytest.fixture(scope="module")
def served():
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    require("the XR bundles", IWER_BUNDLE.is_file() and XR_BUNDLE.is_file(), "make setup (npm ci, npm run build)")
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


def open_xr_page(browser, url: str, errors: list[str]):
    page = browser.new_page(viewport={"width": 640, "height": 400})
    page.add_init_script(path=str(IWER_BUNDLE))
    page.add_init_script(INSTALL_IWER)
    page.on("console", lambda m: errors.append(f"{m.text} @ {m.location}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url + "/xr/")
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
        page.locator("#enter-vr").click()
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


def xr_shot(page, path: pathlib.Path) -> np.ndarray:
    """(H, W, 3) RGB of the page while the emulated session fills it with the XR framebuffer."""
    frames = page.evaluate("() => window.rfxr.xrFrames")
    page.wait_for_function(f"() => window.rfxr.xrFrames > {frames + 3}", timeout=30_000)
    page.screenshot(path=str(path))
    return cv2.imread(str(path))[:, :, ::-1].astype(np.float32)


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
        page.evaluate("() => window.rfxr.session.end()")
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
        page.evaluate("() => window.rfxr.teleop.ws.close()")
        wait_stopped(runtime, timeout_s=2.0)
        page.wait_for_function("() => window.rfxr.teleop.ws && window.rfxr.teleop.ws.readyState === 1", timeout=10_000)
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
        page.evaluate("() => window.rfxr.teleop.ws.send(JSON.stringify({type: 'estop_reset'}))")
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
