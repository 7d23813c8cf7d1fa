"""Two operator consoles in Debian's Chromium (Playwright) drive two simulated robots of one server:
each picks its robot in the console's picker, takes control and drives with the keyboard; each
console's 3D view shows both robots' twins (each in its colour) and both robots' live points, and
its telemetry is its own robot's. Screenshots of both consoles go to $RF_SHOTS (when set)."""

from __future__ import annotations

import os
import pathlib

import pytest

from conftest import require
from rf.config import parse_config
from server.auth import AuthPolicy
from server.fleet import Fleet
from server.threaded import ThreadedServer, free_port
from server.viewer.viser_loop import run_on_loop
from support import wait_for
from test_console_browser import CHROMIUM, CHROMIUM_ARGS

pytestmark = pytest.mark.browser
REPO = pathlib.Path(__file__).resolve().parent.parent
CAMERA = {"width": 96, "height": 54, "rate_hz": 5}


def fleet_config():
    """Two simulated robots facing each other across the maze's northern passage; a light scene."""
    sim = {"type": "sim", "maze": "maze.yaml", "camera": CAMERA}
    return parse_config({
        "robots": [
            {"name": "north", "colour": "#e6781e", "link": {**sim, "route": "A"},
             "start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
            {"name": "south", "colour": "#2896e6", "link": {**sim, "route": "D"},
             "start_pose": {"x_m": 1.5, "y_m": -0.7, "yaw_rad": 3.14159}},
        ],
        "scene": {"maze": {"n_gaussians": 4000, "seed": 0}},
        "viewer": {"cloud_rate_hz": 3, "camera_rate_hz": 10, "scene_preview_gaussians": 0, "point_size_m": 0.03},
        "teleop": {"lease_timeout_s": 10.0},  # software WebGL can stall a page for seconds
        "server": {"viser_port": free_port()},
    }, REPO / "configs")


@pytest.mark.timeout(480)  # two browsers with software WebGL on a shared 2-core machine
def test_two_consoles_drive_two_robots_and_each_view_shows_both() -> None:
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    fleet = Fleet.from_config(fleet_config())
    served = ThreadedServer(fleet, AuthPolicy(None, loopback=True))
    viewer = fleet.default.viewer
    try:
        with sync_playwright() as p:
            # A browser each: a page in a browser's background draws no frames and its view's socket
            # misses its pings (two operators at two machines, as it would be).
            browsers = [p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS) for _ in range(2)]
            pages = {}
            for name, browser in zip(("north", "south"), browsers):
                page = browser.new_page(viewport={"width": 1280, "height": 760})
                page.goto(served.url + "/")
                page.wait_for_function("() => window.rf && window.rf.robots.length === 2", timeout=30_000)
                page.select_option("#robot", name)
                page.wait_for_function(f"() => rf.state && rf.state.robot === '{name}'", timeout=30_000)
                pages[name] = page
            wait_for(lambda: len(viewer.clients()) == 2, 60, "both 3D views to connect")
            # Each view has the other robot's twin beside the default robot's own.
            wait_for(lambda: all("south" in v.robot_twins for v in viewer.clients().values()), 30, "the twins")
            for name, page in pages.items():
                assert page.is_visible("#robot-pick") and page.text_content("#t-robots").count("free") == 2
                assert f"{name} (here)" in page.text_content("#t-robots")
            for name, page in pages.items():
                page.click("#lease-btn")
                page.wait_for_function("() => rf.leaseMine", timeout=20_000)
                page.click("#cam-follow")  # the follow camera follows the robot this console drives
            try:
                wait_for(lambda: sorted((v.mode, v.follow_robot or "") for v in viewer.clients().values())
                         == [("follow", ""), ("follow", "south")], 60, "each view to follow its console's robot")
            except AssertionError as exc:
                views = [(v.mode, v.follow_robot, v.console_tag) for v in viewer.clients().values()]
                banners = [p.text_content("#banner") for p in pages.values()]
                raise AssertionError(f"{exc}: views {views}, banners {banners}") from None
            before = {r.name: r.pose_2d() for r in fleet}
            for page in pages.values():
                page.keyboard.down("KeyW")
            # Two pages hold keys at once: each drives its own robot through its own socket.
            wait_for(lambda: all(abs(r.pose_2d()[0] - before[r.name][0]) > 0.03 for r in fleet), 30,
                     "both robots to drive forward")
            for page in pages.values():
                page.keyboard.up("KeyW")
            north_x, south_x = fleet.get("north").pose_2d()[0], fleet.get("south").pose_2d()[0]
            assert north_x > before["north"][0] and south_x < before["south"][0]  # each forward along its heading
            for name, page in pages.items():
                held = page.evaluate("() => rf.state.robots.map((r) => [r.name, r.lease_holder !== null])")
                assert held == [["north", True], ["south", True]]
                assert page.evaluate("() => rf.state.robot") == name
            wait_for(lambda: fleet.combined.last is not None
                     and (fleet.combined.last.points_world[:, 0] < -1.1).any()
                     and (fleet.combined.last.points_world[:, 0] > 1.1).any(), 30, "both robots' live points")
            shots = os.environ.get("RF_SHOTS")
            if shots:
                pathlib.Path(shots).mkdir(parents=True, exist_ok=True)
                for page in pages.values():
                    page.click("#cam-free")
                wait_for(lambda: all(v.mode == "free" for v in viewer.clients().values()), 60, "the free cameras")

                def overview():  # both robots and both clouds in one frame (on viser's loop, as the view's own updates)
                    for v in viewer.clients().values():
                        v.client.camera.position = (0.5, -1.75, 1.35)  # inside the room, under its ceiling
                        v.client.camera.look_at = (-0.2, 0.1, 0.0)

                run_on_loop(viewer.server.get_event_loop(), overview)
                # Without the change highlight (magenta: the small test scene explains few points),
                # each robot's points show their own tint.
                assert served.http.put("/api/v1/view", json={"layers": {"changes": False}}).status_code == 200
                for name, page in pages.items():
                    page.wait_for_timeout(8000)  # software WebGL under load: a few frames
                    page.screenshot(path=f"{shots}/fleet_console_{name}.png", timeout=180_000)
            for browser in browsers:
                browser.close()
    finally:
        served.close()
