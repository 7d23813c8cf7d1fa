"""Clickjacking, tried in Debian's Chromium as an attacker would: a page of another loopback origin
(another port) frames the console, the XR page and the API docs nearly transparent over a decoy.

Each frame must be refused by the browser (the pages' `frame-ancestors`), and the click-through
attack (the decoy placed over the framed console's "Take control", then W held) must take no lease
and move nothing. The framed console's own requests would be same-origin, so the browser guard
cannot stop this; only the page policy can.
"""

from __future__ import annotations

import contextlib
import http.server
import math
import json
import os
import pathlib
import tempfile
import threading
import time

import pytest

from conftest import require
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer, free_port
from support import wait_for
from test_console_browser import CHROMIUM, CHROMIUM_ARGS, light_browser_config

pytestmark = pytest.mark.browser
# What each framed page shows once it has loaded (a refused frame shows none of it).
PAGES = {"/": "#lease-btn", "/xr/": "canvas", "/docs": "#swagger-ui .info"}


def attacker_page(target: str) -> bytes:
    """The decoy under a 5 %-opacity frame of `target`, 800 × 480 at the top left, so that the decoy's
    button sits where the framed console's "Take control" is."""
    return f"""<!doctype html><html><head><title>win a prize</title><style>
      body {{ margin: 0; }}
      #decoy {{ position: absolute; left: 410px; top: 8px; width: 120px; height: 30px; }}
      iframe {{ position: absolute; left: 0; top: 0; width: 800px; height: 480px; border: 0; opacity: 0.05; }}
    </style></head><body><button id="decoy">Claim prize</button>
    <iframe id="victim" src="{target}"></iframe></body></html>""".encode()


@contextlib.contextmanager
def serving_attacker(target: str):
    """A plain HTTP server on another loopback port: its origin is http://localhost:PORT."""
    body = attacker_page(target)

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:
            pass

    port = free_port()
    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://localhost:{port}/"
    finally:
        server.shutdown()
        server.server_close()


@pytest.fixture(scope="module")
def victim():
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    runtime = Runtime(light_browser_config())
    served = ThreadedServer(runtime, AuthPolicy(None, loopback=True))
    wait_for(lambda: runtime.pose_2d() is not None, 30, "the simulated robot's first pose")
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        # A profile with desktop Chrome's default of third-party storage allowed: headless Chromium
        # denies a framed page its sessionStorage, which stops the framed console by accident (its
        # first line reads it) and would hide the attack (before the page policy it took the lease
        # and drove the robot 14 cm in 3 s here).
        pathlib.Path(profile, "Default").mkdir()
        pathlib.Path(profile, "Default", "Preferences").write_text(json.dumps(
            {"profile": {"cookie_controls_mode": 0, "block_third_party_cookies": False,
                         "default_content_setting_values": {"cookies": 1}}}))
        browser = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS,
                                                       viewport={"width": 800, "height": 480})
        yield browser, served
        browser.close()
    served.close()


def _victim_frame(page):
    return page.frame_locator("#victim")


@pytest.mark.parametrize("path", list(PAGES))
def test_a_page_of_another_origin_cannot_frame_the_page(victim, path: str) -> None:
    browser, served = victim
    page = browser.new_page()
    refusals: list[str] = []
    page.on("console", lambda m: refusals.append(m.text) if "frame-ancestors" in m.text else None)
    try:
        with serving_attacker(served.url + path) as attacker:
            page.goto(attacker)
            wait_for(lambda: refusals, 15, "Chromium to refuse the frame (a frame-ancestors report)")
            assert _victim_frame(page).locator(PAGES[path]).count() == 0
    finally:
        page.close()
    # The page itself still loads where it is not framed.
    page = browser.new_page()
    try:
        page.goto(served.url + path)
        page.wait_for_selector(PAGES[path], state="attached", timeout=30_000)
    finally:
        page.close()


def test_a_click_through_drive_attempt_takes_no_lease_and_moves_nothing(victim) -> None:
    """The decoy is clicked where the framed console's "Take control" is, then W is held for 3 s."""
    browser, served = victim
    runtime = served.runtime
    commands: list = []
    unsubscribe = runtime.arbiter.targets.subscribe(commands.append)
    page = browser.new_page()
    try:
        with serving_attacker(served.url + "/") as attacker:
            page.goto(attacker)
            time.sleep(3.0)  # as long as the console takes to load and connect when it is not refused
            x0, y0, _ = runtime.pose_2d()
            page.mouse.click(470, 22)  # on the decoy, under the frame's "Take control"
            time.sleep(1.0)
            page.keyboard.down("w")
            time.sleep(3.0)
            page.keyboard.up("w")
            x1, y1, _ = runtime.pose_2d()
    finally:
        page.close()
        unsubscribe()
    assert runtime.arbiter.lease_holder is None
    assert [c for c in commands if c.linear_mps or c.angular_rps] == []
    assert math.hypot(x1 - x0, y1 - y0) < 0.002
