"""Cameras, overlays (live points, twin) depth-tested against the splats, and the real guitar."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import viser.transforms as vtf

from rf.frames import Sim3, se2_to_se3
from rf.render.cameras import FollowCameraConfig, RenderCamera
from rf.render.errors import RenderError
from rf.render.renderer import Renderer
from rf.render.view import RenderInputs, encode, render_view
from rf.scene.io import load_scene
from tests.render_scenes import wall

WALL_RGB = np.array([0.2, 0.6, 0.9]) * 255


def _look_x(width: int = 64, height: int = 48) -> RenderCamera:
    return RenderCamera.look_at([0, 0, 0], [1, 0, 0], RenderCamera.intrinsics_from_fov(width, height, 60))


def test_look_at_axes_and_degenerate_inputs() -> None:
    cam = _look_x()
    R = cam.T_world_camera.rotation().as_matrix()
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)  # optical axis along +x world
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)  # image right = world -y
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # image down = world -z
    top_down = RenderCamera.look_at([0, 0, 5], [0, 0, 0], cam.intrinsics)  # along up: still defined
    assert np.isfinite(top_down.T_world_camera.as_matrix()).all()
    with pytest.raises(RenderError, match="coincide"):
        RenderCamera.look_at([1, 2, 3], [1, 2, 3], cam.intrinsics)
    with pytest.raises(RenderError, match="finite"):
        RenderCamera.look_at([math.nan, 0, 0], [1, 0, 0], cam.intrinsics)
    with pytest.raises(RenderError, match="zero"):
        RenderCamera.from_xyz_wxyz([0, 0, 0], [0, 0, 0, 0], cam.intrinsics)


def test_follow_camera_rides_behind_and_above_looking_along_the_heading() -> None:
    config = FollowCameraConfig(back_m=0.6, up_m=0.4)
    cam = RenderCamera.follow(se2_to_se3(1.0, 2.0, math.pi / 2), RenderCamera.intrinsics_from_fov(64, 48, 60), config)
    np.testing.assert_allclose(cam.position_world, [1.0, 1.4, 0.4], atol=1e-9)
    forward = cam.T_world_camera.rotation().as_matrix()[:, 2]
    assert forward[1] > 0.7 and forward[2] < -0.1  # along +y (the heading), pitched down


def test_inria_camera_entry_and_registration() -> None:
    R = vtf.SO3.from_x_radians(0.3).as_matrix()
    entry = {"id": 0, "img_name": "0001", "width": 80, "height": 60, "position": [1, 2, 3], "rotation": R.tolist(), "fx": 70.0, "fy": 71.0}
    cam = RenderCamera.from_inria(entry)
    np.testing.assert_allclose(cam.T_world_camera.as_matrix()[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(cam.position_world, [1, 2, 3])
    assert (cam.intrinsics.fx, cam.intrinsics.fy, cam.width) == (70.0, 71.0, 80)
    T = Sim3(2.0, vtf.SO3.from_z_radians(0.5), np.array([0.1, 0.0, -1.0]))
    moved = RenderCamera.from_inria(entry, T)
    np.testing.assert_allclose(moved.position_world, T.apply([1, 2, 3]))
    with pytest.raises(RenderError, match="malformed"):
        RenderCamera.from_inria({"id": 3, "width": 80})


def test_live_point_in_front_of_the_wall_shows_and_behind_it_is_hidden() -> None:
    renderer = Renderer(wall(x_m=2.0), "cpu")
    cam = _look_x()
    colours = np.array([[255, 0, 0], [0, 255, 0]], np.uint8)
    for x_m, visible in ((1.0, True), (3.0, False)):
        inputs = RenderInputs(renderer, np.array([[x_m, 0.1, 0.0], [x_m, -0.3, 0.0]], np.float32), colours, point_radius_px=2)
        frame = render_view(inputs, cam)
        centre = frame.rgb[22:27, 26:32].reshape(-1, 3).astype(int)  # where world y = +0.1 lands
        has_red = bool(np.any((centre[:, 0] > 200) & (centre[:, 1] < 50)))
        assert has_red == visible
        if visible:
            assert frame.depth[frame.rgb[..., 0] > 200].min() == pytest.approx(1.0, abs=0.01)
        else:
            assert np.abs(centre - WALL_RGB).max() < 20  # only the wall there


def test_twin_shows_in_the_follow_view_and_hides_behind_a_wall() -> None:
    config = FollowCameraConfig()
    pose = se2_to_se3(0.5, 0.0, 0.0)
    intr = RenderCamera.intrinsics_from_fov(96, 72, config.vertical_fov_deg)
    frame = render_view(RenderInputs(None, T_world_base=pose, background_rgb=(1.0, 1.0, 1.0)), RenderCamera.follow(pose, intr, config))
    drawn = np.isfinite(frame.depth)
    assert 0.02 < drawn.mean() < 0.5  # the robot, not the whole frame
    rows, cols = np.nonzero(drawn)
    assert abs(cols.mean() - 47.5) < 6 and rows.mean() > 36  # centred, in the lower half
    assert frame.rgb[drawn].mean() < 150  # dark plates and wheels against white
    # Behind a wall (wall at x = 2, robot at x = 3, seen from the origin): hidden.
    hidden = render_view(RenderInputs(Renderer(wall(2.0), "cpu"), T_world_base=se2_to_se3(3.0, 0.0, 0.0)), _look_x())
    assert np.abs(hidden.rgb.reshape(-1, 3).astype(int) - WALL_RGB).max(axis=1).min() < 20
    assert np.all(hidden.depth[np.isfinite(hidden.depth)] < 2.5)


def test_guitar_renders_non_blank_and_deterministic(fixtures_dir) -> None:
    scene = load_scene(fixtures_dir / "splats" / "guitar.compressed.ply")
    assert scene.count == 90_854
    # A viewpoint from the cloud's principal axes: 3 m along the thinnest axis (the body's normal).
    centre = np.median(scene.means, axis=0)
    _, axes = np.linalg.eigh(np.cov((scene.means - centre).T))
    cam = RenderCamera.look_at(centre + 3.0 * axes[:, 0], centre, RenderCamera.intrinsics_from_fov(160, 120, 50), up=-axes[:, 1])
    renderer = Renderer(scene, "cpu")
    first = encode(render_view(RenderInputs(renderer), cam))
    frame = render_view(RenderInputs(renderer), cam)
    assert encode(frame) == first
    image = cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (120, 160, 3)
    covered = np.isfinite(frame.depth).mean()
    assert 0.1 < covered < 0.6  # the guitar fills part of the frame
    lit = frame.rgb[np.isfinite(frame.depth)]
    assert lit.std() > 25 and lit.mean() > 50  # textured and lit, not a flat blob
    assert np.median(frame.depth[np.isfinite(frame.depth)]) == pytest.approx(3.0, abs=0.5)


def test_nearest_live_point_wins_whatever_the_order() -> None:
    cam = _look_x()
    pts = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], np.float32)  # same pixel, 1 m and 2 m away
    cols = np.array([[255, 0, 0], [0, 0, 255]], np.uint8)
    for order in ([0, 1], [1, 0]):
        frame = render_view(RenderInputs(None, pts[order], cols[order], point_radius_px=2), cam)
        assert frame.rgb[23:25, 31:33, 0].min() == 255 and frame.rgb[23:25, 31:33, 2].max() == 0
        assert frame.depth[23:25, 31:33] == pytest.approx(1.0)
