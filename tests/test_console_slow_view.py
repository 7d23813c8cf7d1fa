"""A slow browser still drives: the console in Chromium with software WebGL (swiftshader) against the
default, full config (configs/sim_maze.yaml: the 200k-Gaussian maze, the simulator's HD720
camera at 30 Hz, fusion and the localiser), on this 2-core machine. The 3D view renders a frame
in hundreds of milliseconds here; the console takes control, drives with W and stops on release,
and reports its command round trip."""

from __future__ import annotations

import math
import os
import pathlib

import pytest

from conftest import require
from rf.config import load_config
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer, free_port
from support import wait_for
from test_console_browser import CHROMIUM, CHROMIUM_ARGS, hold_w_until_it_moves_then_release

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]
REPO = pathlib.Path(__file__).resolve().parent.parent


def test_a_console_in_software_webgl_takes_control_drives_and_stops_with_the_full_config(capsys) -> None:
    require("chromium", os.path.exists(CHROMIUM), "apt-get install chromium (make system-packages)")
    from playwright.sync_api import sync_playwright

    runtime = Runtime(load_config(REPO / "configs" / "sim_maze.yaml", {"server": {"viser_port": free_port()}}))
    served = ThreadedServer(runtime, AuthPolicy(None, loopback=True))
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.goto(served.url + "/")
            wait_for(lambda: runtime.viewer.clients(), 60, "the 3D view to connect")
            page.wait_for_function("() => window.rf && window.rf.state && window.rf.state.link_state === 'connected'",
                                   timeout=60_000)
            page.locator("#lease-btn").click()
            wait_for(lambda: runtime.arbiter.lease_holder == "console", 20, "the console to take control")
            hold_w_until_it_moves_then_release(page, runtime, stop_within_s=2.0)
            assert runtime.arbiter.lease_holder == "console", "the console lost control while its view was slow"
            rtt = page.evaluate("() => window.rf.rtt")
            step = page.evaluate("() => window.rf.viewStep")
            late_ms = page.evaluate("() => window.rf.viewLateMs")
            browser.close()
    finally:
        served.close()
    assert rtt is not None and rtt["n"] > 10 and math.isfinite(rtt["p99"])
    with capsys.disabled():
        print(f"\n  software WebGL, full config: command RTT p50 {rtt['p50']:.0f} ms, p99 {rtt['p99']:.0f} ms "
              f"over {rtt['n']}; view step {step} (its timer {late_ms:.0f} ms late)")
