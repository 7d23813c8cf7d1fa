"""FusionPipeline on synthetic frames: placement, colours, voxels, budget, trail, inputs, config."""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.frames import camera_mount, se2_to_se3
from rf.fusion import FrameDropped, FusionConfig, FusionInputError, FusionPipeline, PoseBuffer
from rf.fusion.colour import colormap_colours
from rf.fusion.pipeline import transform_points
from rf.links.base import Odometry, PointCloudFrame, RgbdFrame

CAM = PinholeCamera(60.0, 60.0, 31.5, 23.5, 64, 48)


def room_depth(seed: int = 0) -> np.ndarray:
    """(48, 64) u16 mm: a tilted wall 0.6–1.6 m away, a box in front, some holes."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:48, 0:64]
    z = 0.6 + u / 64.0 + 0.3 * v / 48.0
    z[10:25, 20:35] = 0.45
    d = np.round(z * 1000).astype(np.uint16)
    d[rng.random(d.shape) < 0.05] = 0
    return d


def texture(h: int, w: int) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([(u * 4) % 256, (v * 5) % 256, (u * v) % 256], -1).astype(np.uint8)


def pipeline(poses: PoseBuffer | None = None, T_base_camera: vtf.SE3 | None = None, T_world_odom: vtf.SE3 | None = None, **cfg: object) -> FusionPipeline:
    return FusionPipeline(
        FusionConfig(**cfg),
        T_base_camera if T_base_camera is not None else vtf.SE3.identity(),
        T_world_odom if T_world_odom is not None else vtf.SE3.identity(),
        poses if poses is not None else PoseBuffer(),
    )


def pinhole_points(depth_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference back-projection in float64: ((N, 3) camera points, (N,) flat pixel index) of readings."""
    idx = np.flatnonzero(depth_mm.ravel())
    v, u = np.divmod(idx, CAM.width)
    z = depth_mm.ravel()[idx] / 1000.0
    return np.stack([(u - CAM.cx) * z / CAM.fx, (v - CAM.cy) * z / CAM.fy, z], 1), idx


def test_placement_uses_the_pose_interpolated_at_capture_time() -> None:
    poses = PoseBuffer()
    poses.add(Odometry(10.0, se2_to_se3(0.0, 0.0, 0.0)))
    poses.add(Odometry(11.0, se2_to_se3(1.0, 0.5, 1.0)))
    poses.add(Odometry(12.0, se2_to_se3(5.0, 5.0, 3.0)))  # latest odometry: must not be used
    T_base_camera = camera_mount(0.08, 0.0, 0.16, pitch_down_rad=0.1)
    T_world_odom = se2_to_se3(2.0, -1.0, 0.5)
    pipe = pipeline(poses, T_base_camera, T_world_odom, voxel_size_m=0.0)
    depth = room_depth()
    cloud = pipe.fuse(RgbdFrame(10.25, depth, 0.001, CAM))
    T = (T_world_odom @ se2_to_se3(0.25, 0.125, 0.25) @ T_base_camera).as_matrix()
    p_cam, _ = pinhole_points(depth)
    expected = p_cam @ T[:3, :3].T + T[:3, 3]
    assert cloud.points_world.shape == expected.shape
    assert np.abs(cloud.points_world - expected).max() < 1e-5
    assert cloud.stamp_s == 10.25
    assert np.allclose(cloud.T_world_camera.as_matrix(), T)


def test_self_tracked_camera_pose_takes_precedence_and_needs_no_odometry() -> None:
    T = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_rpy_radians(0.3, -0.2, 2.0), np.array([1.0, 2.0, 3.0]))
    cloud = pipeline(voxel_size_m=0.0).fuse(RgbdFrame(5.0, room_depth(), 0.001, CAM, T_world_camera=T))
    p_cam, _ = pinhole_points(room_depth())
    assert np.abs(cloud.points_world - (p_cam @ T.as_matrix()[:3, :3].T + T.translation())).max() < 1e-5


def test_missing_pose_drops_the_frame_with_a_reason() -> None:
    poses = PoseBuffer()
    pipe = pipeline(poses)
    with pytest.raises(FrameDropped) as e:
        pipe.fuse(RgbdFrame(1.0, room_depth(), 0.001, CAM))
    assert e.value.reason == "pose_empty"
    poses.add(Odometry(2.0, se2_to_se3(0.0, 0.0, 0.0)))
    poses.add(Odometry(2.1, se2_to_se3(0.0, 0.0, 0.0)))
    for stamp, reason in ((1.0, "pose_too_old"), (3.0, "pose_not_yet")):
        with pytest.raises(FrameDropped) as e:
            pipe.fuse(RgbdFrame(stamp, room_depth(), 0.001, CAM))
        assert e.value.reason == reason
    stats = pipe.stats
    assert stats.frames_in == 3 and stats.fused == 0
    assert stats.dropped == {"pose_empty": 1, "pose_too_old": 1, "pose_not_yet": 1}


def test_rgb_and_bgr_give_the_same_points() -> None:
    rgb = texture(48, 64)
    a = pipeline().fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, rgb, "rgb", vtf.SE3.identity()))
    b = pipeline().fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, rgb[..., ::-1].copy(), "bgr", vtf.SE3.identity()))
    assert np.array_equal(a.points_world, b.points_world)
    assert np.array_equal(a.colors, b.colors)
    assert len(np.unique(a.colors, axis=0)) > 10


@pytest.mark.parametrize("factor", [2, 3])
def test_colour_of_another_resolution_is_registered_by_scaling(factor: int) -> None:
    rgb = texture(48, 64)
    big = np.repeat(np.repeat(rgb, factor, axis=0), factor, axis=1)  # each depth pixel → factor² block
    same = pipeline().fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, rgb, "rgb", vtf.SE3.identity()))
    scaled = pipeline().fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, big, "rgb", vtf.SE3.identity()))
    assert np.array_equal(same.colors, scaled.colors)
    # Half resolution: depth pixel (u, v) takes colour pixel (u // 2, v // 2).
    half = rgb[::2, ::2].copy()
    cloud = pipeline(voxel_size_m=0.0).fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, half, "rgb", vtf.SE3.identity()))
    _, idx = pinhole_points(room_depth())
    v, u = np.divmod(idx, 64)
    assert np.array_equal(cloud.colors, half[v // 2, u // 2])


def test_without_colour_points_are_coloured_by_height_or_range() -> None:
    T = camera_mount(0.0, 0.0, 0.5, pitch_down_rad=0.3)  # camera 0.5 m up, looking down a bit
    frame = RgbdFrame(0.0, room_depth(), 0.001, CAM, None, "rgb", T)
    by_height = pipeline(colour_mode="height", height_colour_range_m=(-0.5, 1.0)).fuse(frame)
    assert np.array_equal(by_height.colors, colormap_colours(by_height.points_world[:, 2], -0.5, 1.0))
    by_range = pipeline(colour_mode="range").fuse(frame)
    z_cam = transform_points(by_range.points_world, T.inverse().as_matrix())[:, 2]
    assert np.array_equal(by_range.colors, colormap_colours(z_cam, 0.1, 2.5))
    assert len(np.unique(by_height.colors, axis=0)) > 5
    low, high = colormap_colours(np.array([0.0, 1.0]), 0.0, 1.0)
    assert low[2] > low[0] and high[0] > high[2]  # Turbo: blue at the bottom, red at the top


def test_voxel_first_keeps_the_first_pixel_of_every_voxel() -> None:
    """Fast image path vs a plain np.unique reference on the same float64 world points."""
    depth = room_depth()
    T = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_rpy_radians(0.1, 0.2, 0.7), np.array([0.31, -0.27, 0.05]))
    for voxel_size in (0.01, 0.037):
        cloud = pipeline(voxel_size_m=voxel_size).fuse(RgbdFrame(0.0, depth, 0.001, CAM, T_world_camera=T))
        p_cam, idx = pinhole_points(depth)
        p = p_cam @ T.as_matrix()[:3, :3].T + T.translation()
        _, first = np.unique(np.floor(p / voxel_size).astype(np.int64), axis=0, return_index=True)
        expected = p[np.sort(first)]
        got = cloud.points_world[np.lexsort(cloud.points_world.T[::-1])]
        expected = expected[np.lexsort(expected.T[::-1])]
        # Float32 vs float64 may put a point lying within ~1e-6 m of a voxel face on the other
        # side; this synthetic scene has none, so the sets are equal.
        assert got.shape == expected.shape
        assert np.abs(got - expected).max() < 1e-5
        assert cloud.dropped["voxel"] == len(idx) - len(expected)


def test_voxel_mean_of_a_depth_image_matches_a_reference() -> None:
    depth, rgb = room_depth(), texture(48, 64)
    T = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_rpy_radians(0.1, 0.2, 0.7), np.array([0.31, -0.27, 0.05]))
    cloud = pipeline(voxel_size_m=0.02, voxel_mode="mean").fuse(RgbdFrame(0.0, depth, 0.001, CAM, rgb, "rgb", T))
    p_cam, idx = pinhole_points(depth)
    p = p_cam @ T.as_matrix()[:3, :3].T + T.translation()
    _, inverse, counts = np.unique(np.floor(p / 0.02).astype(np.int64), axis=0, return_inverse=True, return_counts=True)
    mean_p = np.stack([np.bincount(inverse, p[:, i]) for i in range(3)], 1) / counts[:, None]
    cols = rgb.reshape(-1, 3)[idx]
    mean_c = np.stack([np.bincount(inverse, cols[:, i]) for i in range(3)], 1) / counts[:, None]
    o_got, o_exp = np.lexsort(cloud.points_world.T[::-1]), np.lexsort(mean_p.T[::-1])
    assert len(cloud) == len(counts)
    assert np.abs(cloud.points_world[o_got] - mean_p[o_exp]).max() < 1e-5
    assert np.abs(cloud.colors[o_got].astype(int) - np.round(mean_c[o_exp])).max() <= 1


def test_voxel_mean_averages_points_and_colours() -> None:
    rng = np.random.default_rng(3)
    centres = rng.integers(-50, 50, (200, 3)) * 0.02 + 0.01 + np.array([0.0, 0.0, 2.0])  # 2 cm voxel centres
    centres = np.unique(centres, axis=0)
    reps = rng.integers(1, 6, len(centres))
    pts = np.repeat(centres, reps, axis=0) + rng.uniform(-0.006, 0.006, (reps.sum(), 3))  # inside the voxel
    cols = rng.integers(0, 256, (len(pts), 3)).astype(np.uint8)
    order = rng.permutation(len(pts))
    frame = PointCloudFrame(0.0, pts[order].astype(np.float32), cols[order], T_world_camera=vtf.SE3.identity())
    cloud = pipeline(voxel_size_m=0.02, voxel_mode="mean", max_range_m=10.0).fuse(frame)
    group = np.repeat(np.arange(len(centres)), reps)
    mean_p = np.stack([np.bincount(group, pts[:, i]) / reps for i in range(3)], 1)
    mean_c = np.stack([np.bincount(group, cols[:, i]) / reps for i in range(3)], 1)
    o_got, o_exp = np.lexsort(cloud.points_world.T[::-1]), np.lexsort(mean_p.T[::-1])
    assert len(cloud) == len(centres)
    assert np.abs(cloud.points_world[o_got] - mean_p[o_exp]).max() < 1e-5
    assert np.abs(cloud.colors[o_got].astype(int) - np.round(mean_c[o_exp])).max() <= 1
    assert cloud.dropped["voxel"] == len(pts) - len(centres)


def test_point_cloud_frames_are_filtered_like_depth() -> None:
    pts = np.array([[0, 0, 1.0], [0, 0, 0.05], [0, 0, 3.0], [np.nan, 0, 1.0], [0.1, 0.2, 2.0]], np.float32)
    cloud = pipeline(voxel_size_m=0.0).fuse(PointCloudFrame(0.0, pts, None, T_world_camera=vtf.SE3.identity()))
    assert np.allclose(cloud.points_world, pts[[0, 4]])
    assert cloud.dropped == {"invalid": 1, "out_of_range": 2, "voxel": 0, "budget": 0}


def test_float_depth_with_nan_and_inf() -> None:
    depth = room_depth().astype(np.float32) / 1000.0
    depth[0, :4] = [np.nan, np.inf, -np.inf, 0.0]
    depth[1, :2] = [0.05, 4.0]
    mm = pipeline(voxel_size_m=0.0).fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, T_world_camera=vtf.SE3.identity()))
    m = pipeline(voxel_size_m=0.0).fuse(RgbdFrame(0.0, depth, 1.0, CAM, T_world_camera=vtf.SE3.identity()))
    assert m.dropped["invalid"] == mm.dropped["invalid"] + int(np.count_nonzero(room_depth()[0, :4])) + 0
    assert m.dropped["out_of_range"] == 2
    assert np.all(np.isfinite(m.points_world))
    vox = pipeline().fuse(RgbdFrame(0.0, depth, 1.0, CAM, T_world_camera=vtf.SE3.identity()))
    assert np.all(np.isfinite(vox.points_world)) and len(vox) > 100


def test_point_budget_is_deterministic_and_counted() -> None:
    frame = RgbdFrame(0.0, room_depth(), 0.001, CAM, texture(48, 64), "rgb", vtf.SE3.identity())
    full = pipeline(voxel_size_m=0.0).fuse(frame)
    a = pipeline(voxel_size_m=0.0, max_points=500).fuse(frame)
    b = pipeline(voxel_size_m=0.0, max_points=500).fuse(frame)
    assert len(a) == 500 and np.array_equal(a.points_world, b.points_world)
    assert not a.points_world.flags.writeable and not a.colors.flags.writeable  # shared with the trail
    assert a.dropped["budget"] == len(full) - 500
    # An even spread, not the first 500 rows of the image.
    assert a.points_world[:, 1].max() - a.points_world[:, 1].min() > 0.9 * np.ptp(full.points_world[:, 1])


def test_trail_keeps_older_frames_faded_in_world_space() -> None:
    pipe = pipeline(voxel_size_m=0.0, trail_frames=2, trail_fade=0.6)
    rgb = np.full((48, 64, 3), (250, 10, 10), np.uint8)
    clouds = []
    for k in range(4):
        T = vtf.SE3.from_translation(np.array([float(k), 0.0, 0.0]))  # each frame 1 m further along x
        clouds.append(pipe.fuse(RgbdFrame(float(k), room_depth(), 0.001, CAM, rgb, "rgb", T)))
    n = len(clouds[0])
    assert [c.frames for c in clouds] == [1, 2, 3, 3]
    last = clouds[-1]
    assert len(last) == 3 * n and last.stamp_s == 3.0
    for age in range(3):
        sel = last.age_frames == age
        assert np.count_nonzero(sel) == n
        assert np.allclose(last.points_world[sel], clouds[3 - age].points_world[: n], atol=1e-6)
        w = 0.6 * age / 2
        expected = np.round(np.array([250, 10, 10]) * (1 - w) + 128 * w)
        assert np.abs(last.colors[sel].astype(int) - expected).max() <= 1
    # The budget goes to the newest frame first.
    small = pipeline(voxel_size_m=0.0, trail_frames=2, max_points=n + n // 2)
    for k in range(3):
        c = small.fuse(RgbdFrame(float(k), room_depth(), 0.001, CAM, rgb, "rgb", vtf.SE3.identity()))
    assert np.count_nonzero(c.age_frames == 0) == n and np.count_nonzero(c.age_frames == 1) == n // 2
    assert np.count_nonzero(c.age_frames == 2) == 0 and c.dropped["budget"] == 0


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(depth=np.zeros((47, 64), np.uint16)), "64x47"),
        (dict(depth=np.zeros((48, 64), np.int32)), "uint16 or float32"),
        (dict(depth=[[0]]), "numpy array"),
        (dict(depth_scale_m=0.0), "depth_scale_m"),
        (dict(depth_scale_m=float("nan")), "depth_scale_m"),
        (dict(color=np.zeros((48, 64), np.uint8)), "color"),
        (dict(color=np.zeros((48, 64, 3), np.float32)), "color"),
        (dict(color=np.zeros((48, 100, 3), np.uint8)), "aspect"),
        (dict(color=np.zeros((48, 64, 3), np.uint8), color_order="rbg"), "color_order"),
        (dict(stamp_s=float("nan"), T_world_camera=None), "finite"),
    ],
)
def test_bad_frames_raise_one_error_type_and_change_nothing(change: dict, message: str) -> None:
    poses = PoseBuffer()
    poses.add(Odometry(0.0, se2_to_se3(0.0, 0.0, 0.0)))
    pipe = pipeline(poses, trail_frames=3)
    fields = dict(stamp_s=0.0, depth=room_depth(), depth_scale_m=0.001, camera=CAM, T_world_camera=vtf.SE3.identity())
    fields.update(change)
    with pytest.raises(FusionInputError, match=message):
        pipe.fuse(RgbdFrame(**fields))
    assert pipe.stats.dropped == {"bad_input": 1} and pipe.stats.fused == 0
    good = pipe.fuse(RgbdFrame(0.0, room_depth(), 0.001, CAM, T_world_camera=vtf.SE3.identity()))
    assert good.frames == 1  # the bad frame left no trace in the trail


def test_config_validation() -> None:
    FusionConfig()
    for bad in (dict(nonsense=1), dict(min_range_m=3.0), dict(voxel_size_m=0.0005), dict(max_points=0),
                dict(colour_mode="rainbow"), dict(height_colour_range_m=(1.0, 0.0)), dict(trail_frames=-1)):
        with pytest.raises(pydantic.ValidationError):
            FusionConfig(**bad)
    assert FusionConfig.model_validate({"max_range_m": 4.0, "trail_frames": 5}).trail_frames == 5
    assert math.isclose(FusionConfig().max_range_m, 2.5)


def test_a_point_cloud_too_spread_for_the_voxel_grid_is_a_bad_frame() -> None:
    """rf.voxel's own error (it sits below fusion) comes out of the pipeline as a bad input, counted."""
    pipe = pipeline(voxel_size_m=0.001)  # the range check is on z: x may be a kilometre out
    pts = np.array([[0, 0, 1.0], [1e6, 0, 1.0]], np.float32)
    with pytest.raises(FusionInputError, match="64 bits"):
        pipe.fuse(PointCloudFrame(0.0, pts, None, T_world_camera=vtf.SE3.identity()))
    assert pipe.stats.dropped == {"bad_input": 1}
