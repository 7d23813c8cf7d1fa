"""The WebXR page with several robots, in Debian's Chromium with IWER's emulated Meta Quest 3:
`/xr/?robot=NAME` drives that robot (its own teleop socket and lease; the other robot keeps still),
names it on the HUD, and draws the other robot's twin at its pose; an unknown name is an error on
the page."""

from __future__ import annotations

import math

import pytest

from server.auth import AuthPolicy
from server.fleet import Fleet
from server.threaded import ThreadedServer
from support import wait_for
from test_console_browser import pose, wait_stopped
from test_fleet_browser import fleet_config
from test_xr_browser import browser, drive_forward, enter_vr, neutral, open_xr_page, require_xr_page, xr_shot  # noqa: F401 (browser: the fixture)

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def served():
    require_xr_page()
    fleet = Fleet.from_config(fleet_config())
    server = ThreadedServer(fleet, AuthPolicy(None, loopback=True))
    yield server, fleet
    server.close()


@pytest.mark.timeout(300)
def test_the_headset_drives_the_robot_its_url_names_and_shows_the_other(served, browser, tmp_path) -> None:
    server, fleet = served
    south, north = fleet.get("south"), fleet.get("north")
    errors: list[str] = []
    page = open_xr_page(browser, server.url, errors, "?robot=south")
    try:
        page.wait_for_function("() => window.rfxr && window.rfxr.state && window.rfxr.state.robot === 'south'"
                               " && window.rfxr.state.link_state === 'connected'", timeout=60_000)
        # The other robot's twin, at north's telemetry pose (three.js world root: x, y as the world's).
        page.wait_for_function("() => rfxr.otherTwins.has('north') && rfxr.otherTwins.get('north').pose", timeout=30_000)
        assert page.evaluate("() => [...rfxr.otherTwins.keys()]") == ["north"]
        shown = page.evaluate("() => rfxr.otherTwins.get('north').pose")
        nx, ny, _ = pose(north)
        assert math.hypot(shown["x_m"] - nx, shown["y_m"] - ny) < 0.05
        enter_vr(page)
        page.wait_for_function("() => rfxr.hud.lines.includes('robot south')", timeout=10_000)  # the HUD names it
        xr_shot(page, tmp_path / "xr_fleet_south.png")  # for people to look at ($RF_XR_SHOTS)
        n0, s0 = pose(north), pose(south)
        try:
            drive_forward(page, south)
            wait_for(lambda: math.hypot(pose(south)[0] - s0[0], pose(south)[1] - s0[1]) > 0.01, 30, "south to move")
            # The lease and the command are south's: north is neither leased nor commanded.
            assert north.arbiter.state().lease_holder is None
            assert north.arbiter.state().command.is_zero
        finally:
            neutral(page)
        wait_stopped(south)
        assert math.hypot(pose(north)[0] - n0[0], pose(north)[1] - n0[1]) < 0.005
        assert not [e for e in errors if "GPU stall" not in e], errors
    finally:
        page.close()


def test_an_unknown_robot_is_an_error_on_the_page(served, browser) -> None:
    server, _ = served
    errors: list[str] = []
    page = open_xr_page(browser, server.url, errors, "?robot=west")
    try:
        page.wait_for_function("() => document.getElementById('status').classList.contains('error')", timeout=30_000)
        text = page.text_content("#status")
        assert 'no robot named "west"' in text and "north" in text and "south" in text
    finally:
        page.close()
