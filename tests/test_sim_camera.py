"""The simulated RGB-D camera: exact depth against the maze, both renderers agree, noise options."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser.transforms as vtf

from rf.frames import camera_mount, se2_to_se3
from rf.sim.camera import SimCamera
from rf.sim.config import SimCameraConfig, SimLinkConfig
from rf.sim.geometry import build_geometry
from rf.sim.maze import load_maze
from rf.sim.texture import SurfaceTexture
from rf.sim.world import SimWorld

MOUNT = camera_mount(0.08, 0.0, 0.16)


@pytest.fixture(scope="module")
def geometry():
    return build_geometry(load_maze())


@pytest.fixture(scope="module")
def camera(geometry):
    cfg = SimCameraConfig(width=320, height=180)
    return SimCamera(geometry, SurfaceTexture(geometry), cfg.intrinsics(), cfg.min_depth_m, cfg.max_depth_m)


def _free_poses(geometry, n, seed):
    rng = np.random.default_rng(seed)
    poses = []
    while len(poses) < n:
        x, y = rng.uniform(-1.7, 1.7, 2)
        if geometry.circle_clearance(x, y, 0.105) > 0:
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    return poses


def _back_project(view, camera, T_world_camera):
    k = camera.camera
    vs, us = np.nonzero(view.depth_m > 0)
    z = view.depth_m[vs, us].astype(np.float64)
    p_cam = np.stack([(us - k.cx) / k.fx * z, (vs - k.cy) / k.fy * z, z], axis=1)
    return T_world_camera.apply(p_cam), vs, us


def test_intrinsics_are_zed_mini_like():
    k = SimCameraConfig().intrinsics()
    assert (k.width, k.height) == (1280, 720)
    h, v = (math.degrees(a) for a in k.fov_rad)
    assert h == pytest.approx(85, abs=1.5) and v == pytest.approx(54, abs=0.01)


def test_depth_is_exact_against_the_maze(geometry, camera):
    """Every depth pixel, back-projected with the true pose, lies on a maze surface within 1 mm."""
    for x, y, yaw in _free_poses(geometry, 8, seed=1):
        T_world_camera = se2_to_se3(x, y, yaw) @ MOUNT
        view = camera.render(T_world_camera)
        p_world, _, _ = _back_project(view, camera, T_world_camera)
        assert p_world.shape[0] > 0.5 * view.depth_m.size
        assert geometry.distance_to_surfaces(p_world[::3]).max() < 1e-3  # a third of the pixels: speed


def test_general_renderer_matches_the_fast_one(geometry, camera):
    for x, y, yaw in _free_poses(geometry, 3, seed=2):
        T = se2_to_se3(x, y, yaw) @ MOUNT
        fast, ref = camera._render_level(T, with_surface=True), camera._render_general(T, with_surface=True)
        np.testing.assert_allclose(fast.depth_m, ref.depth_m, atol=1e-5)
        assert (fast.surface_id == ref.surface_id).mean() > 0.999
        assert (np.abs(fast.color.astype(int) - ref.color).max(axis=2) == 0).mean() > 0.99


def test_any_pose_renders_exactly(geometry, camera):
    """Pitched, raised and rolled cameras (the general renderer) are exact too."""
    poses = [
        se2_to_se3(-1.7, -1.7, 0.785) @ camera_mount(0.0, 0.0, 1.2, pitch_down_rad=0.6),
        se2_to_se3(0.5, 0.7, -1.0) @ camera_mount(0.08, 0.0, 0.16, pitch_down_rad=0.3),
        se2_to_se3(-0.5, -0.6, 2.0) @ MOUNT @ vtf.SE3.from_rotation(vtf.SO3.from_z_radians(0.4)),
    ]
    for T in poses:
        view = camera.render(T)
        p_world, _, _ = _back_project(view, camera, T)
        assert p_world.shape[0] > 1000
        assert geometry.distance_to_surfaces(p_world[::3]).max() < 1e-3


def test_range_limits_and_colour_format(geometry, camera):
    view = camera.render(se2_to_se3(-1.5, 0.7, 0.0) @ MOUNT)
    valid = view.depth_m[view.depth_m > 0]
    assert view.depth_m.dtype == np.float32 and view.color.dtype == np.uint8
    assert view.color.shape == (180, 320, 3) and view.color.flags.c_contiguous
    assert valid.min() >= 0.1 and valid.max() <= 2.5
    assert (view.depth_m == 0).any()  # the far room wall is beyond 2.5 m
    assert len(np.unique(view.color.reshape(-1, 3), axis=0)) > 20  # textured


def test_noise_and_dropout_are_optional_and_seeded():
    def frame(**camera):
        cfg = SimLinkConfig(camera={"width": 160, "height": 90, **camera})
        return SimWorld(cfg, MOUNT).capture_frame()

    clean = frame()
    noisy = frame(depth_noise_m_at_1m=0.01, dropout_fraction=0.1)
    again = frame(depth_noise_m_at_1m=0.01, dropout_fraction=0.1)
    np.testing.assert_array_equal(noisy.depth, again.depth)
    both = (clean.depth > 0) & (noisy.depth > 0)
    rel = (noisy.depth[both] - clean.depth[both]) / clean.depth[both] ** 2
    assert 0.007 < rel.std() < 0.013
    dropped = (clean.depth > 0) & (noisy.depth == 0)
    assert 0.07 < dropped.sum() / (clean.depth > 0).sum() < 0.13
    assert clean.depth_scale_m == 1.0 and clean.color_order == "rgb"
