"""The shown pose and the simulator's truth are compared at one link-clock stamp.

The shown pose is odometry's, interpolated to now or (now past it) its newest sample; the truth
read "now" beside it differs by the motion since that sample (and, on a loaded machine, by what
the simulator did while the state was built: up to 7 simulated seconds measured), which is no
localisation error. Here odometry arrives 0.2 s late (its `latency_s`), so its newest sample is
always 0.2 s old: the truth now is 4 cm ahead of it, the truth at the pose's stamp is on it.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from rf.config import parse_config
from rf.links.base import VelocityCommand
from server.runtime import Runtime
from server.state import build_state
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
LATENCY_S, SPEED_MPS = 0.2, 0.2


@pytest.fixture
def runtime():
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "manual_step": True, "camera": {"enabled": False},
                 "odometry": {"latency_s": LATENCY_S}},
        "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "scene": {"enabled": False},
        "localise": {"enabled": False},
    }, REPO / "configs")
    runtime = Runtime(config, with_viewer=False)
    runtime.link.start()
    runtime.link.odometry.subscribe(runtime.poses.add)
    yield runtime
    runtime.link.close()


def test_the_truth_in_the_state_is_for_the_shown_poses_stamp(runtime) -> None:
    link = runtime.link
    truths = []
    for _ in range(100):  # 1 s at 0.2 m/s straight ahead
        link.send_velocity(VelocityCommand(SPEED_MPS, 0.0))
        link.step(0.01)
        truths.append((link.now_s(), link.true_pose().translation()[:2]))
    state = build_state(runtime)
    now_m = link.true_pose().translation()[:2]
    shown = np.array([state.pose_world.x_m, state.pose_world.y_m])
    truth = np.array([state.truth_pose_world.x_m, state.truth_pose_world.y_m])
    assert state.link_stamp_s - state.pose_stamp_s == pytest.approx(LATENCY_S, abs=0.021)  # its newest sample
    assert np.linalg.norm(shown - now_m) > 0.8 * SPEED_MPS * LATENCY_S  # behind the robot now ...
    assert np.linalg.norm(shown - truth) < 0.002  # ... and where the robot was then
    assert runtime.shown_pose_error_m() == pytest.approx(float(np.linalg.norm(shown - truth)), abs=1e-6)
    stamp_s, recorded = min(truths, key=lambda t: abs(t[0] - state.pose_stamp_s))
    assert np.linalg.norm(recorded - truth) < SPEED_MPS * 0.011  # interpolated within one physics step


def test_true_pose_at_interpolates_and_knows_its_span(runtime) -> None:
    link = runtime.link
    start_s = link.now_s()
    for _ in range(50):
        link.send_velocity(VelocityCommand(SPEED_MPS, 0.5))
        link.step(0.01)
    halfway = link.true_pose_at(start_s + 0.255)
    before, after = link.true_pose_at(start_s + 0.25), link.true_pose_at(start_s + 0.26)
    expected = (before.translation() + after.translation()) / 2
    assert np.linalg.norm(halfway.translation() - expected) < 1e-4
    assert link.true_pose_at(start_s - 10.0) is None and link.true_pose_at(link.now_s() + 1.0) is None
    assert np.allclose(link.true_pose_at(link.now_s()).translation(), link.true_pose().translation())


def test_a_trial_start_drops_the_simulators_backlog_and_keeps_its_clock() -> None:
    """A simulator held up (a busy start-up) would catch up by running the robot many times faster
    than real time during the next trial; `drop_backlog` (the study's start state) goes on at its
    speed from there: the lag counts from zero, the clock carries on without a jump."""
    from rf.sim.config import SimLinkConfig
    from rf.sim.link import SimLink
    import time
    import viser.transforms as vtf

    link = SimLink(SimLinkConfig(camera={"enabled": False}, physics_hz=1000.0), vtf.SE3.identity())
    step = link.world.step

    def slow_step(dt_s):  # a busy machine: at most ~500 of the 1000 steps a second
        time.sleep(0.002)
        return step(dt_s)

    link.world.step = slow_step
    link.start()
    try:
        wait_for(lambda: link.lag_s() > 0.5, 10.0, "the simulator to fall behind")
        before_s, wall_before_s = link.now_s(), time.monotonic()
        dropped_s = link.drop_backlog()
        lag_after_s, after_s = link.lag_s(), link.now_s()
        # The simulator keeps running meanwhile, at most as fast as the wall clock (slow_step holds
        # it to half), so both bounds are the wall time this window took, measured, not a guess
        # that a loaded machine overruns; a backlog kept or a clock moved by it is 0.5 s or more.
        window_s = time.monotonic() - wall_before_s + 0.01
        assert dropped_s > 0.5
        assert lag_after_s <= window_s  # the lag counts from the drop
        assert before_s <= after_s <= before_s + window_s  # no jump in its clock, either way
    finally:
        link.close()


def test_a_second_trial_has_no_truth_from_before_its_robot_was_placed(runtime) -> None:
    """Placing the robot for the next trial forgets the last trial's ground truth: a stamp from
    before the move has no truth (not the old route's pose), the move's own stamp is the new start."""
    link = runtime.link
    for _ in range(50):
        link.send_velocity(VelocityCommand(SPEED_MPS, 0.0))
        link.step(0.01)
    before_s = link.now_s() - 0.1
    assert link.true_pose_at(before_s) is not None  # route A's drive, still in the history
    placed_s = link.place_at_route_start("B")
    assert link.true_pose_at(before_s) is None
    x, y, _ = link.route_start("B")
    assert np.allclose(link.true_pose_at(placed_s).translation()[:2], (x, y))
    link.step(0.01)
    assert np.allclose(link.true_pose_at(placed_s).translation()[:2], (x, y))  # at rest there since
