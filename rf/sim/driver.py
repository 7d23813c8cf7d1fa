"""A scripted driver: turn towards the active route's next goal, then drive to it.

Every leg of the study routes in configs/maze.yaml is a straight line through an entrance or a
passage, so heading control suffices. Used by `rf sim run` and by end-to-end tests.
"""

from __future__ import annotations

import math

from rf.links.diff_drive_odometry import wrap_angle
from rf.sim.robot import clamp
from rf.sim.world import SimWorld


def goal_command(
    world: SimWorld, max_linear_mps: float = 0.2, max_angular_rps: float = 1.5, gain: float = 3.0
) -> tuple[float, float]:
    """(linear m/s, angular rad/s) towards the next goal of the active route; zero once all are reached."""
    if world.goal_index >= len(world.goals):
        return 0.0, 0.0
    goal = world.goals[world.goal_index]
    return heading_command(world.true_pose_2d(), (goal.x_m, goal.y_m), max_linear_mps, max_angular_rps, gain)


def heading_command(
    pose: tuple[float, float, float], goal_xy: tuple[float, float],
    max_linear_mps: float = 0.2, max_angular_rps: float = 1.5, gain: float = 3.0,
) -> tuple[float, float]:
    """(linear m/s, angular rad/s) from a world pose (x, y, yaw) towards a world point: turn, then drive."""
    x, y, yaw = pose
    error = wrap_angle(math.atan2(goal_xy[1] - y, goal_xy[0] - x) - yaw)
    angular = clamp(gain * error, max_angular_rps)
    linear = max_linear_mps * max(0.0, math.cos(error)) ** 4 if abs(error) < 0.6 else 0.0
    return linear, angular
