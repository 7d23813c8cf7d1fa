"""Several simulated robots in one maze (`rf.sim.bodies`): each keeps clear of the others' discs
(a bump is a collision event naming the robot) and each one's depth camera sees the others."""

from __future__ import annotations

import math

import numpy as np

from rf.frames import camera_mount
from rf.sim.bodies import BODY_RADIUS_M, SimBodies
from rf.sim.config import SimLinkConfig
from rf.sim.maze import Pose2D, load_maze
from rf.sim.world import SimWorld

MAZE = load_maze()
MOUNT = camera_mount(0.08, 0.0, 0.16)
CAMERA = {"width": 160, "height": 90, "rate_hz": 10.0}
BLUE = (40, 150, 230)


def pair() -> tuple[SimWorld, SimWorld]:
    """a at (-1.0, 1.5) facing east, b 0.6 m ahead of it, in the free strip north of the maze."""
    bodies = SimBodies()
    a = SimWorld(SimLinkConfig(camera=CAMERA, start_pose=Pose2D(x_m=-1.0, y_m=1.5, yaw_rad=0.0)), MOUNT, maze=MAZE,
                 bodies=bodies, name="a")
    b = SimWorld(SimLinkConfig(camera=CAMERA, start_pose=Pose2D(x_m=-0.4, y_m=1.5, yaw_rad=math.pi)), MOUNT,
                 maze=MAZE, bodies=bodies, name="b", colour=BLUE)
    return a, b


def test_a_robot_sees_the_other_in_its_depth_camera() -> None:
    a, _ = pair()
    frame = a.capture_frame()
    row, col = 45, 80  # the optical centre: level, at the camera's height, on b's side
    camera_x = -1.0 + 0.08
    assert abs(frame.depth[row, col] - (-0.4 - BODY_RADIUS_M - camera_x)) < 0.005
    assert np.abs(frame.color[row, col].astype(int) - np.array(BLUE)).max() < 0.5 * 255  # b's colour, shaded
    alone = SimWorld(SimLinkConfig(camera=CAMERA, start_pose=Pose2D(x_m=-1.0, y_m=1.5, yaw_rad=0.0)), MOUNT, maze=MAZE)
    assert alone.capture_frame().depth[row, col] == 0 or alone.capture_frame().depth[row, col] > 1.0  # nothing there


def test_a_robot_stops_against_the_other_and_says_whom_it_bumped() -> None:
    a, b = pair()
    a.command(0.2, 0.0)
    events = []
    for _ in range(50):  # 5 s at 0.2 m/s would carry a 1 m: b stands 0.6 m ahead
        events += [d.message for d in a.step(0.1) if d.topic == "events"]
        b.step(0.1)
    gap_m = math.hypot(a.robot.x_m - b.robot.x_m, a.robot.y_m - b.robot.y_m) - 2 * a.config.robot.radius_m
    assert -1e-6 <= gap_m < 0.005, gap_m
    assert [e.message for e in events if e.kind == "collision"] == ["bumped into robot b"]
