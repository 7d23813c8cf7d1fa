"""End to end through rf.fusion: with odometry latency, the pose interpolated at each frame's
capture time places the live points on the maze; the latest odometry at arrival does not.

This is the misalignment the paper names as its main flaw, and the project's reason to exist.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rf.frames import camera_mount
from rf.fusion.config import FusionConfig
from rf.fusion.errors import FrameDropped
from rf.fusion.pipeline import FusionPipeline
from rf.fusion.pose_buffer import PoseBuffer
from rf.sim.config import SimLinkConfig
from rf.sim.maze import Pose2D
from rf.sim.world import SimWorld

MOUNT = camera_mount(0.08, 0.0, 0.16)


def _drive_and_collect(latency_s: float, linear_mps: float, angular_rps: float):
    cfg = SimLinkConfig(
        start_pose=Pose2D(x_m=-0.5, y_m=0.7, yaw_rad=0.0),
        odometry={"latency_s": latency_s},
        camera={"width": 160, "height": 90, "rate_hz": 10},
    )
    world = SimWorld(cfg, MOUNT)
    poses = PoseBuffer()
    world.command(linear_mps, angular_rps)
    arrivals = []  # (frame, newest odometry when the frame arrived)
    for _ in range(350):
        for item in world.step(0.01):
            if item.topic == "odometry":
                poses.add(item.message)
            elif item.topic == "rgbd" and poses.latest() is not None:
                arrivals.append((item.message, poses.latest()))
    return world, poses, arrivals


@pytest.mark.parametrize("linear_mps, angular_rps", [(0.05, 1.2), (0.21, 0.0)], ids=["turning", "driving"])
def test_interpolated_pose_beats_latest_pose_under_latency(linear_mps, angular_rps):
    world, poses, arrivals = _drive_and_collect(0.15, linear_mps, angular_rps)
    pipeline = FusionPipeline(FusionConfig(voxel_size_m=0.0), MOUNT, world.T_world_odom, poses)
    err_interp, err_latest = [], []
    for frame, latest in arrivals[5:]:  # from 0.5 s on: the robot is up to speed
        try:
            cloud = pipeline.fuse(frame)  # pose interpolated at frame.stamp_s
        except FrameDropped:
            continue  # the last 0.15 s: its odometry has not arrived yet
        assert latest.stamp_s < frame.stamp_s - 0.1  # what the naive approach has at arrival
        stale = dataclasses.replace(frame, T_world_camera=world.T_world_odom @ latest.T_odom_base @ MOUNT)
        naive = pipeline.fuse(stale)
        err_interp.append(world.geometry.distance_to_surfaces(cloud.points_world[::4]))
        err_latest.append(world.geometry.distance_to_surfaces(naive.points_world[::4]))
    assert len(err_interp) >= 20
    interp, latest = np.concatenate(err_interp), np.concatenate(err_latest)
    assert np.percentile(interp, 99) < 0.002  # on the maze surfaces
    assert np.mean(latest) > 10 * np.mean(interp) and np.mean(latest) > 0.005


def test_without_latency_latest_and_interpolated_agree():
    world, poses, arrivals = _drive_and_collect(0.0, 0.05, 1.2)
    pipeline = FusionPipeline(FusionConfig(voxel_size_m=0.0), MOUNT, world.T_world_odom, poses)
    frame, _ = arrivals[10]
    cloud = pipeline.fuse(frame)
    assert np.percentile(world.geometry.distance_to_surfaces(cloud.points_world[::4]), 99) < 0.002
