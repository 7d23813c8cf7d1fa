"""The numba depth-image kernel vs a plain numpy reference: the first kept pixel of each voxel."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.fusion import FusionConfig, FusionInputError, FusionPipeline, PoseBuffer
from rf.fusion.colour import colour_index_map
from rf.fusion.image_voxels import first_pixel_per_voxel, ray_axes
from rf.links.base import RgbdFrame

REPO = pathlib.Path(__file__).resolve().parents[1]


def reference(
    depth: np.ndarray, scale: float, cam: PinholeCamera, T: np.ndarray, voxel: float, lo_m: float, hi_m: float
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """np.unique on the voxel keys of all back-projected kept pixels, first occurrence, raster order.

    The same float arithmetic as the kernel (float32 depth in metres, float64 rays and placement,
    floor(p · (1 / voxel))), so the sets must be identical, not merely close.
    """
    d32 = depth.astype(np.float32) * np.float32(scale)  # (H, W) metres
    if depth.dtype == np.uint16:
        readings = depth != 0
        keep = (depth >= max(1, np.ceil(lo_m / scale - 1e-9))) & (depth <= np.floor(hi_m / scale + 1e-9))
    else:
        readings = (d32 > 0) & (d32 < np.inf)
        keep = (d32 >= np.float32(lo_m)) & (d32 <= np.float32(hi_m))
    idx = np.flatnonzero(keep)  # (N,) raster order
    v, u = np.divmod(idx, cam.width)
    z = d32.reshape(-1)[idx].astype(np.float64)
    rx, ry = ray_axes(cam)
    x, y = rx[u] * z, ry[v] * z
    p = np.stack([T[i, 0] * x + T[i, 1] * y + T[i, 2] * z + T[i, 3] for i in range(3)], 1)  # (N, 3) world
    _, first = np.unique(np.floor(p * (1.0 / voxel)).astype(np.int64), axis=0, return_index=True)
    first = np.sort(first)  # first occurrence, in raster order
    return idx[first], p[first], int(np.count_nonzero(readings)), int(idx.shape[0])


def assert_matches(depth: np.ndarray, scale: float, cam: PinholeCamera, T: np.ndarray, voxel: float, lo_m: float, hi_m: float) -> int:
    pix, pts, readings, kept = first_pixel_per_voxel(depth, scale, cam, T, voxel, lo_m, hi_m)
    ref_pix, ref_pts, ref_readings, ref_kept = reference(depth, scale, cam, T, voxel, lo_m, hi_m)
    assert (readings, kept) == (ref_readings, ref_kept)
    assert np.array_equal(pix, ref_pix)
    assert pts.dtype == np.float32 and np.abs(pts - ref_pts).max() < 1e-6  # float32 of the same float64 point
    return int(pix.shape[0])


@pytest.fixture(scope="module")
def redwood(fixtures_dir: pathlib.Path) -> tuple[PinholeCamera, np.ndarray, np.ndarray, np.ndarray]:
    root = fixtures_dir / "rgbd" / "redwood"
    info = json.loads((root / "camera_primesense.json").read_text())
    K = np.asarray(info["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T  # stored column-major
    cam = PinholeCamera.from_K(K, info["width"], info["height"])
    rows = [line.split() for line in (root / "trajectory.log").read_text().splitlines() if line.strip()]
    T = np.array(rows[1:5], dtype=np.float64)
    depth = cv2.imread(str(root / "depth" / "00000.png"), cv2.IMREAD_UNCHANGED)
    bgr = cv2.imread(str(root / "color" / "00000.jpg"), cv2.IMREAD_COLOR)
    return cam, depth, bgr, T


def synthetic() -> tuple[PinholeCamera, np.ndarray, np.ndarray]:
    """(96, 128) float32 metres with 0, NaN, ±inf, negative and out-of-range pixels; a tilted pose."""
    rng = np.random.default_rng(7)
    cam = PinholeCamera(100.0, 100.0, 63.5, 47.5, 128, 96)
    v, u = np.mgrid[0:96, 0:128]
    depth = (0.5 + u / 60.0 + 0.4 * v / 96.0 + rng.normal(0, 0.002, (96, 128))).astype(np.float32)
    bad = rng.random(depth.shape)
    depth[bad < 0.04] = 0.0
    depth[(bad >= 0.04) & (bad < 0.07)] = np.nan
    depth[(bad >= 0.07) & (bad < 0.08)] = np.inf
    depth[(bad >= 0.08) & (bad < 0.09)] = -np.inf
    depth[(bad >= 0.09) & (bad < 0.10)] = -0.5
    depth[:3, :5] = 0.05  # too near
    T = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_rpy_radians(0.2, -0.3, 1.1), np.array([1.234, -0.567, 0.089]))
    return cam, depth, T.as_matrix()


def test_redwood_frame_equals_the_numpy_reference(redwood) -> None:
    cam, depth, _, T = redwood
    assert assert_matches(depth, 0.001, cam, T, 0.01, 0.1, 2.5) > 50_000
    assert assert_matches(depth, 0.001, cam, T, 0.037, 0.3, 1.7) > 1_000  # other voxel, other range


def test_synthetic_float_frame_with_invalid_pixels_equals_the_reference() -> None:
    cam, depth, T = synthetic()
    for voxel in (0.01, 0.003):
        assert assert_matches(depth, 1.0, cam, T, voxel, 0.1, 2.5) > 1_000
    assert assert_matches(depth * np.float32(1000.0), 0.001, cam, T, 0.01, 0.1, 2.5) > 1_000  # scaled float depth
    mm = np.nan_to_num(depth * 1000, nan=0, posinf=0, neginf=0).clip(0, 65535).astype(np.uint16)
    assert assert_matches(mm, 0.001, cam, T, 0.01, 0.1, 2.5) > 1_000


def test_more_voxels_than_the_first_table_holds() -> None:
    """1 mm voxels on a 640×480 frame: ~150k voxels, past the initial table; it grows and stays exact."""
    rng = np.random.default_rng(2)
    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
    depth = rng.integers(300, 2500, (480, 640)).astype(np.uint16)  # noise: nearly every pixel its own voxel
    assert assert_matches(depth, 0.001, cam, np.eye(4), 0.001, 0.1, 2.5) > 150_000
    assert assert_matches(depth // 50 * 50, 0.001, cam, np.eye(4), 0.01, 0.1, 2.5) > 1_000  # and then a normal frame


def test_pipeline_frame_with_colour_of_another_resolution() -> None:
    """Through FusionPipeline: the reference pixels, their points, counts and scaled-colour lookup."""
    cam, depth, T = synthetic()
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (192, 256, 3), dtype=np.uint8)  # twice the depth resolution
    pipe = FusionPipeline(FusionConfig(max_points=1_000_000), vtf.SE3.identity(), vtf.SE3.identity(), PoseBuffer())
    cloud = pipe.fuse(RgbdFrame(0.0, depth, 1.0, cam, rgb, "rgb", vtf.SE3.from_matrix(T)))
    pix, pts, readings, kept = reference(depth, 1.0, cam, T, 0.01, 0.1, 2.5)
    assert np.abs(cloud.points_world - pts).max() < 1e-6
    expected_rgb = rgb.reshape(-1, 3)[colour_index_map(128, 96, 256, 192)[pix]]
    assert np.array_equal(cloud.colors, expected_rgb)
    assert cloud.dropped == {
        "invalid": depth.size - readings, "out_of_range": readings - kept, "voxel": kept - len(pix), "budget": 0
    }


def test_threads_fuse_concurrently_with_their_own_scratch(redwood) -> None:
    cam, depth, _, T = redwood
    expected = first_pixel_per_voxel(depth, 0.001, cam, T, 0.01, 0.1, 2.5)[0]
    other_depth, other_T = depth[::-1].copy(), T @ np.diag([1.0, -1.0, -1.0, 1.0])
    other = first_pixel_per_voxel(other_depth, 0.001, cam, other_T, 0.01, 0.1, 2.5)[0]
    failures: list[str] = []

    def work(d: np.ndarray, t: np.ndarray, want: np.ndarray) -> None:
        for _ in range(5):
            if not np.array_equal(first_pixel_per_voxel(d, 0.001, cam, t, 0.01, 0.1, 2.5)[0], want):
                failures.append("differs")

    jobs = ((depth, T, expected), (other_depth, other_T, other), (depth, T, expected))
    threads = [threading.Thread(target=work, args=job) for job in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []


def test_a_grid_too_fine_to_key_is_a_clear_error() -> None:
    cam = PinholeCamera(0.5, 0.5, 31.5, 23.5, 64, 48)  # a ~180° field of view: rays 60× longer than z
    with pytest.raises(FusionInputError, match="64 bits"):
        first_pixel_per_voxel(np.full((48, 64), 1000, np.uint16), 0.001, cam, np.eye(4), 0.001, 0.1, 50.0)


def test_no_writable_numba_cache_falls_back_to_compiling(tmp_path: pathlib.Path) -> None:
    """A read-only install with no usable cache directory: a warning, then the kernel still runs."""
    shutil.copytree(REPO / "rf", tmp_path / "rf", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "rf" / "fusion" / "__pycache__").write_text("")  # a file: numba cannot make its cache dir here
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(HOME="/dev/null", XDG_CACHE_HOME="/dev/null/cache", PYTHONDONTWRITEBYTECODE="1")
    code = (
        "import logging; logging.basicConfig()\n"
        "import numpy as np\n"
        "from rf.camera import PinholeCamera\n"
        "from rf.fusion import image_voxels\n"
        "image_voxels.warm_up()\n"
        "cam = PinholeCamera(50.0, 50.0, 15.5, 11.5, 32, 24)\n"
        "print(image_voxels.first_pixel_per_voxel(np.full((24, 32), 1500, np.uint16), 0.001, cam, np.eye(4), 0.01, 0.1, 2.5)[0].shape[0])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "numba cache unavailable" in out.stderr and "_first_pixels" in out.stderr
    assert int(out.stdout.strip()) > 10


def test_float64_and_strided_depth_use_the_two_compiled_variants() -> None:
    from rf.fusion.image_voxels import _first_pixels

    cam, depth, T = synthetic()
    first_pixel_per_voxel(depth, 1.0, cam, T, 0.01, 0.1, 2.5)
    mm = np.nan_to_num(depth * 1000, nan=0, posinf=0, neginf=0).clip(0, 65535).astype(np.uint16)
    first_pixel_per_voxel(mm, 0.001, cam, T, 0.01, 0.1, 2.5)
    compiled = len(_first_pixels.signatures)
    wide = np.zeros((96, 256), np.float32)
    wide[:, ::2] = depth
    got = first_pixel_per_voxel(depth.astype(np.float64), 1.0, cam, T, 0.01, 0.1, 2.5)[0]
    strided = first_pixel_per_voxel(wide[:, ::2], 1.0, cam, T, 0.01, 0.1, 2.5)[0]
    assert len(_first_pixels.signatures) == compiled == 2
    assert np.array_equal(got, reference(depth, 1.0, cam, T, 0.01, 0.1, 2.5)[0]) and np.array_equal(strided, got)
