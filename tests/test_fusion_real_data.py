"""The pipeline on real RGB-D frames: Redwood (PrimeSense, mm) and TUM (scale 5000)."""

from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np
import pytest
import viser.transforms as vtf
from scipy.spatial import cKDTree

from rf.camera import PinholeCamera
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.fusion.camera_model import project
from rf.links.base import RgbdFrame


@pytest.fixture(scope="module")
def redwood(fixtures_dir: pathlib.Path) -> dict:
    root = fixtures_dir / "rgbd" / "redwood"
    info = json.loads((root / "camera_primesense.json").read_text())
    K = np.asarray(info["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T  # stored column-major
    cam = PinholeCamera.from_K(K, info["width"], info["height"])
    rows = [line.split() for line in (root / "trajectory.log").read_text().splitlines() if line.strip()]
    poses = [np.array(rows[5 * k + 1 : 5 * k + 5], dtype=np.float64) for k in range(len(rows) // 5)]
    depth = [cv2.imread(str(root / "depth" / f"0000{i}.png"), cv2.IMREAD_UNCHANGED) for i in range(2)]
    color_bgr = [cv2.imread(str(root / "color" / f"0000{i}.jpg"), cv2.IMREAD_COLOR) for i in range(2)]
    return {"cam": cam, "poses": poses, "depth": depth, "bgr": color_bgr}


def _pipeline(**cfg: object) -> FusionPipeline:
    return FusionPipeline(FusionConfig(max_points=1_000_000, **cfg), vtf.SE3.identity(), vtf.SE3.identity(), PoseBuffer())


def test_redwood_intrinsics_are_read_column_major(redwood: dict) -> None:
    cam = redwood["cam"]
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (525.0, 525.0, 319.5, 239.5, 640, 480)
    assert redwood["depth"][0].dtype == np.uint16 and redwood["depth"][0].shape == (480, 640)


def test_redwood_points_lie_in_frustum_and_reproject_to_their_pixels(redwood: dict) -> None:
    cam, depth, bgr = redwood["cam"], redwood["depth"][0], redwood["bgr"][0]
    T_world_camera = vtf.SE3.from_matrix(redwood["poses"][0])
    cloud = _pipeline().fuse(RgbdFrame(1.0, depth, 0.001, cam, bgr, "bgr", T_world_camera))
    assert len(cloud) > 50_000
    assert cloud.points_world.dtype == np.float32 and cloud.colors.dtype == np.uint8
    p_cam = T_world_camera.inverse().as_matrix() @ np.c_[cloud.points_world, np.ones(len(cloud))].T
    p_cam = p_cam[:3].T  # (N, 3) back in the camera frame
    assert p_cam[:, 2].min() >= 0.1 - 1e-4 and p_cam[:, 2].max() <= 2.5 + 1e-4
    uv = project(p_cam, cam)
    assert uv[:, 0].min() >= -0.5 and uv[:, 0].max() <= cam.width - 0.5
    assert uv[:, 1].min() >= -0.5 and uv[:, 1].max() <= cam.height - 0.5
    pix = np.round(uv).astype(int)
    # voxel_mode "first" keeps real measurements: each point is a pixel's back-projection.
    assert np.abs(uv - pix).max() < 0.5
    assert np.abs(uv - pix).max() < 1e-2
    z_image = depth[pix[:, 1], pix[:, 0]].astype(np.float64) * 0.001
    assert np.allclose(p_cam[:, 2], z_image, rtol=1e-5, atol=1e-5)
    assert np.array_equal(cloud.colors, bgr[pix[:, 1], pix[:, 0], ::-1])  # BGR file → RGB points
    n_pixels = cam.width * cam.height
    assert sum(cloud.dropped.values()) + len(cloud) == n_pixels
    assert cloud.dropped["invalid"] == int(np.count_nonzero(depth == 0))
    assert cloud.dropped["out_of_range"] == int(np.count_nonzero(depth > 2500))


def _median_nn(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.median(cKDTree(a).query(b)[0]))


def test_redwood_frames_fused_with_their_poses_overlap(redwood: dict) -> None:
    cam, (d0, d1), (T0, T1) = redwood["cam"], redwood["depth"], redwood["poses"]

    def cloud(depth: np.ndarray, T: np.ndarray, **cfg: object) -> np.ndarray:
        return _pipeline(**cfg).fuse(RgbdFrame(0.0, depth, 0.001, cam, None, "rgb", vtf.SE3.from_matrix(T))).points_world

    # Full range, 1 cm voxels (what the viewer gets). Two samplings of one surface on a 1 cm grid
    # are at most about a voxel apart, so the median must be under 1 cm.
    full = _median_nn(cloud(d0, T0), cloud(d1, T1))
    print(f"\nRedwood 0↔1, 1 cm voxels, 0.1–2.5 m: median NN {1e3 * full:.2f} mm")
    assert full < 0.01

    # Between these two frames the camera moved 2.3 cm down its y and pitched 0.68° about x: a
    # pivot about a point ~1.96 m ahead, where most of the scene is, so there the wrong pose moves
    # points by only ~mm. The motion shows on near surfaces: at z ≤ 1.3 m the wrong pose misplaces
    # points by ≥ 0.023 − 0.0119·1.3 ≈ 8 mm. Unvoxelised, the right pose leaves the pixel
    # footprint (≤ 2.5 mm at 1.3 m) plus PrimeSense noise (~1–2 mm at 1 m).
    near = dict(voxel_size_m=0.0, max_range_m=1.3)
    ref = cloud(d0, T0, **near)
    right = _median_nn(ref, cloud(d1, T1, **near))
    wrong = _median_nn(ref, cloud(d1, T0, **near))
    print(f"Redwood 0↔1, no voxels, ≤ 1.3 m: median NN {1e3 * right:.2f} mm with its pose, "
          f"{1e3 * wrong:.2f} mm with frame 0's pose (×{wrong / right:.1f})")
    assert right < 0.004
    assert wrong > 2.5 * right


def test_tum_depth_scale_5000(fixtures_dir: pathlib.Path) -> None:
    root = fixtures_dir / "rgbd" / "tum"
    depth = cv2.imread(str(root / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    rgb = cv2.cvtColor(cv2.imread(str(root / "TUM_color.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)  # TUM's ROS default intrinsics
    pipe = _pipeline(voxel_size_m=0.0, max_range_m=12.0)
    cloud = pipe.fuse(RgbdFrame(0.0, depth, 1.0 / 5000.0, cam, rgb, "rgb", vtf.SE3.identity()))
    # Measured once: 246,250 readings from 1.464 m to 9.331 m, median 12075 units = 2.415 m.
    assert float(np.median(cloud.points_world[:, 2])) == pytest.approx(2.415, abs=1e-4)
    assert cloud.points_world[:, 2].min() == pytest.approx(1.464, abs=1e-4)
    assert cloud.dropped == {"invalid": 58950, "out_of_range": 0, "voxel": 0, "budget": 0}


def test_redwood_image_voxel_path_matches_float64_reference(redwood: dict) -> None:
    """The image-layout voxel keys (float32, outer sums) vs np.unique on float64 points."""
    cam, depth, T = redwood["cam"], redwood["depth"][0], redwood["poses"][0]
    pipe = _pipeline()
    fast = pipe.fuse(RgbdFrame(0.0, depth, 0.001, cam, None, "rgb", vtf.SE3.from_matrix(T))).points_world
    v, u = np.divmod(np.flatnonzero((depth >= 100) & (depth <= 2500)), cam.width)
    z = depth[v, u] / 1000.0
    p = np.stack([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z], 1) @ T[:3, :3].T + T[:3, 3]
    _, first = np.unique(np.floor(p / 0.01).astype(np.int64), axis=0, return_index=True)
    ref = p[first]
    # Float32 puts a point within ~1e-6 m of a voxel face on either side; on this frame that
    # concerns a few voxels in 60k (measured: 62,618 vs 62,622, 18 representatives differ).
    assert abs(len(fast) - len(ref)) <= 0.0005 * len(ref)
    d_fast = cKDTree(ref).query(fast)[0]
    assert np.count_nonzero(d_fast > 1e-4) <= 0.001 * len(ref)  # the same pixels' points
