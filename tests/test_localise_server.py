"""The localiser through the served app: state fields, the reset route, and the corrected twin.

A real uvicorn server drives the simulator with drift; the robot drives on its own (REST) and the
state must show the corrected pose close to the simulator's truth while odometry alone drifts.
"""

from __future__ import annotations

import math
import pathlib

import pytest

from rf.config import parse_config
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
CONFIG = {
    "link": {"type": "sim", "maze": "maze.yaml", "route": "A",
             "camera": {"width": 320, "height": 180, "rate_hz": 10},
             "odometry": {"linear_scale_error": 0.05, "angular_scale_error": 0.03, "yaw_drift_rps": 0.01}},
    "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
    "scene": {"maze": {"n_gaussians": 200_000, "seed": 0}},
}


@pytest.fixture(scope="module")
def served():
    s = ThreadedServer(Runtime(parse_config(CONFIG, REPO / "configs"), with_viewer=False), AuthPolicy(None, loopback=True))
    yield s
    s.close()


def _state(served) -> dict:
    r = served.http.get("/api/v1/state")
    assert r.status_code == 200, r.text
    return r.json()


def _distance(a: dict, b: dict) -> float:
    return math.hypot(a["x_m"] - b["x_m"], a["y_m"] - b["y_m"])


def test_state_shows_corrected_raw_and_true_pose(served) -> None:
    # A gyro bias of 0.01 rad/s: odometry alone turns the robot standing still by 3° in 5 s.
    wait_for(lambda: _state(served)["localise"]["accepted"] >= 20, 60, "the localiser to register frames")
    wait_for(lambda: abs(_state(served)["localise"]["correction_rad"] or 0) > math.radians(3), 60, "the gyro drift")
    s = _state(served)
    loc = s["localise"]
    assert loc["status"] in ("tracking", "degenerate") and loc["fitness"] > 0.8
    # Ages are now − capture stamp; a loaded machine's simulator runs behind the wall clock, so
    # compare with the newest frame's age: the last good registration is one of the latest frames.
    assert loc["last_good_age_s"] is not None and loc["last_good_age_s"] - s["frames"]["age_s"] < 2.0
    assert {"pose_world", "odom_pose_world", "truth_pose_world"} <= s.keys()
    truth, shown, raw = s["truth_pose_world"], s["pose_world"], s["odom_pose_world"]
    yaw_error = lambda p: abs(math.remainder(p["yaw_rad"] - truth["yaw_rad"], math.tau))  # noqa: E731
    # Served in real time on a shared machine the correction lags its registrations a little
    # (tests/test_localise.py holds the 1° bound with simulated time).
    assert yaw_error(shown) < math.radians(1.5) and _distance(shown, truth) < 0.03
    assert yaw_error(raw) > math.radians(3.0)  # what the twin would show without the localiser


def test_reset_puts_the_correction_back_to_the_start_pose(served) -> None:
    wait_for(lambda: abs(_state(served)["localise"]["correction_rad"] or 0) > math.radians(2), 60, "a correction")
    r = served.http.post("/api/v1/localise/reset")
    assert r.status_code == 200 and r.json()["ok"]
    s = _state(served)
    # Right after the reset the shown pose is odometry alone again (it then glides back).
    assert abs(s["localise"]["correction_rad"]) < math.radians(2)
