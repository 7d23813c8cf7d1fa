"""Robot dynamics, wall contact, odometry, goals and battery of `SimWorld`, stepped deterministically."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rf.frames import camera_mount, yaw_of
from rf.sim.config import SimLinkConfig
from rf.sim.driver import goal_command
from rf.sim.maze import Pose2D, SimConfigError, load_maze
from rf.sim.world import SimWorld

MOUNT = camera_mount(0.08, 0.0, 0.16)


MAZE = load_maze()


def world(**overrides) -> SimWorld:
    overrides.setdefault("camera", {"enabled": False})
    return SimWorld(SimLinkConfig(**overrides), MOUNT, maze=MAZE)


def drain(w: SimWorld, seconds: float, topic: str | None = None):
    out = []
    for _ in range(round(seconds * w.config.physics_hz)):
        out += [d.message for d in w.step(1.0 / w.config.physics_hz) if topic is None or d.topic == topic]
    return out


def test_commands_are_clamped_to_the_board_limits():
    w = world()
    assert w.command(1.0, -5.0) == (0.21, -2.63)
    drain(w, 1.5)
    assert w.robot.linear_mps == pytest.approx(0.21) and w.robot.angular_rps == pytest.approx(-2.63)
    with pytest.raises(ValueError, match="finite"):
        w.command(float("nan"), 0.0)


def test_acceleration_is_limited():
    w = world()
    w.command(0.2, 0.0)
    drain(w, 0.1)
    assert w.robot.linear_mps == pytest.approx(0.5 * 0.1)  # 0.5 m/s² default


def test_driving_into_a_wall_stops_at_contact():
    w = world(start_pose=Pose2D(x_m=0.5, y_m=0.7, yaw_rad=math.pi / 2))  # facing the north wall (y = 1.1)
    w.command(0.21, 0.0)
    events = drain(w, 5.0, "events")
    collisions = [e for e in events if e.kind == "collision"]
    assert len(collisions) == 1 and collisions[0].data["box"] == "wall_north"
    x, y, _ = w.true_pose_2d()
    assert y == pytest.approx(1.1 - 0.105, abs=1e-5)
    assert w.robot.clearance_m() >= 0.0
    assert w.state()["in_contact"] and w.robot.linear_mps == 0.0
    # Turning on the spot and backing away are free.
    w.command(-0.1, 1.0)
    drain(w, 1.0)
    assert not w.state()["in_contact"] and w.true_pose_2d()[1] < 1.1 - 0.105 - 0.01


GEOMETRY = world().geometry


@settings(max_examples=20, deadline=None, database=None)
@given(
    seed=st.integers(0, 10_000),
    legs=st.lists(
        st.tuples(st.floats(-0.3, 0.3), st.floats(-3.0, 3.0), st.floats(0.1, 2.5)), min_size=1, max_size=5
    ),
)
def test_the_robot_never_ends_inside_geometry(seed, legs):
    rng = np.random.default_rng(seed)
    while True:  # a random contact-free start
        x, y = rng.uniform(-1.7, 1.7, 2)
        if GEOMETRY.circle_clearance(x, y, 0.105) > 0:
            break
    w = world(start_pose=Pose2D(x_m=float(x), y_m=float(y), yaw_rad=float(rng.uniform(-3, 3))))
    for linear, angular, seconds in legs:
        w.command(linear, angular)
        for _ in range(round(seconds * 100)):
            w.step(0.01)
            assert w.robot.clearance_m() >= 0.0


def test_a_long_random_drive_bumps_often_and_never_enters_a_wall():
    rng = np.random.default_rng(7)
    w = world(start_pose=Pose2D(x_m=0.5, y_m=-0.7, yaw_rad=0.3))
    collisions = 0
    for _ in range(60):  # 60 legs of 0.5 s at up to full speed
        w.command(float(rng.uniform(-0.1, 0.21)), float(rng.uniform(-1.0, 1.0)))
        for _ in range(50):
            collisions += sum(d.topic == "events" and d.message.kind == "collision" for d in w.step(0.01))
            assert w.robot.clearance_m() >= 0.0
    assert collisions >= 3  # the property above was exercised against walls, not only open floor


def test_odometry_equals_ground_truth_without_errors():
    w = world(route="B")
    seen = []
    for _ in range(2500):  # drive the route (turns, straights) with odometry at 50 Hz
        w.command(*goal_command(w))
        for d in w.step(0.01):
            if d.topic == "odometry":
                truth = w.T_world_odom.inverse() @ w.true_pose()
                seen.append(d.message)
                assert d.message.stamp_s == pytest.approx(w.now_s)
                np.testing.assert_allclose(d.message.T_odom_base.translation(), truth.translation(), atol=1e-9)
                assert yaw_of(d.message.T_odom_base) == pytest.approx(yaw_of(truth), abs=1e-9)
    assert len(seen) == pytest.approx(25 * 50, abs=2)
    assert np.linalg.norm(seen[-1].T_odom_base.translation()) > 1.0


def test_odometry_errors_make_it_drift_and_are_seeded():
    kw = dict(odometry={"linear_scale_error": 0.05, "yaw_drift_rps": 0.01, "angular_noise_rad_per_sqrt_rad": 0.01})
    runs = []
    for _ in range(2):
        w = world(**kw)
        w.command(0.2, 0.3)
        drain(w, 5.0)
        truth = w.T_world_odom.inverse() @ w.true_pose()
        runs.append(w.odometry_pose())
        assert np.linalg.norm(w.odometry_pose().translation() - truth.translation()) > 0.01
    np.testing.assert_array_equal(runs[0].wxyz_xyz, runs[1].wxyz_xyz)


def test_odometry_latency_delays_delivery_not_the_stamp():
    w = world(odometry={"latency_s": 0.1})
    w.command(0.1, 0.0)
    for _ in range(100):
        for d in w.step(0.01):
            if d.topic == "odometry":
                assert w.now_s - 0.1 - 1e-9 <= d.message.stamp_s <= w.now_s - 0.09


def test_goals_are_reached_in_order_with_elapsed_time():
    w = world(route="A")
    events = []
    for _ in range(4000):
        w.command(*goal_command(w))
        events += [d.message for d in w.step(0.01) if d.topic == "events"]
    goals = [e for e in events if e.kind == "sim_goal_reached"]
    assert [e.data["goal"] for e in goals] == ["T1", "T2", "T3"]
    assert all(e.data["route"] == "A" for e in goals)
    elapsed = [e.data["elapsed_s"] for e in goals]
    assert elapsed == sorted(elapsed) and 10 < elapsed[-1] < 40
    assert elapsed[-1] == pytest.approx(goals[-1].stamp_s - w.epoch_s)
    assert goals[-1].data["last"] and not any(e.kind == "collision" for e in events)
    w.select_route("C")
    assert w.goal_index == 0 and w.state()["next_goal"] == "T1"
    with pytest.raises(SimConfigError, match="not in the maze"):
        w.select_route("Q")


def test_battery_drains_slowly():
    w = world()
    w.command(0.2, 0.0)
    readings = drain(w, 5.0, "battery")
    assert len(readings) == 6  # at start, then once a second
    volts = [b.voltage_v for b in readings]
    assert volts == sorted(volts, reverse=True) and 12.0 < volts[-1] < 12.4
    assert 0 < readings[-1].percentage <= 1


def test_bad_configs_name_the_problem():
    with pytest.raises(SimConfigError, match="route 'Z'"):
        world(route="Z")
    with pytest.raises(SimConfigError, match="into the geometry"):
        world(start_pose=Pose2D(x_m=0.0, y_m=0.0))  # inside the centre obstacle
    with pytest.raises(ValueError, match="extra"):
        SimLinkConfig(colour="red")
    with pytest.raises(ValueError, match="dt_s"):
        world().step(-1.0)


@pytest.mark.parametrize("route", ["A", "B", "C", "D"])
def test_every_route_of_the_default_sim_stays_passable_after_the_crate_moves(route):
    """The shipped sim's unmapped objects (two chairs, a crate that moves at 60 s) leave every
    study route drivable by the route law without a collision, in about the same time."""
    import pathlib

    from rf.config import load_config

    config = load_config(pathlib.Path(__file__).resolve().parent.parent / "configs" / "sim_maze.yaml")
    link = config.link.model_copy(update={"camera": config.link.camera.model_copy(update={"enabled": False}),
                                          "odometry": SimLinkConfig().odometry, "route": route})
    w = SimWorld(link, MOUNT, maze=load_maze(link.maze_path(config.base_dir)))
    drain(w, 61.0)  # the crate has moved
    start = w.maze.routes[route].start
    w.place_at(start.x_m, start.y_m, start.yaw_rad)
    w.select_route(route)
    events = []
    for _ in range(6000):
        w.command(*goal_command(w))
        events += [d.message for d in w.step(0.01) if d.topic == "events"]
    goals = [e for e in events if e.kind == "sim_goal_reached"]
    assert [e.data["goal"] for e in goals] == ["T1", "T2", "T3"], [e.message for e in events]
    assert not any(e.kind == "collision" for e in events)
    assert 10 < goals[-1].data["elapsed_s"] < 40
