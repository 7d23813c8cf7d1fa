"""Back-projection: pinhole rays, and raw stereo disparity through Q (the paper's eq. 1) vs OpenCV."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rf.camera import PinholeCamera
from rf.fusion import FusionInputError
from rf.fusion.camera_model import (
    backproject,
    depth_from_disparity,
    project,
    q_from_camera,
    q_matrix,
)


def _disparity(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    d = rng.uniform(2.0, 120.0, (h, w)).astype(np.float32)
    d[rng.random((h, w)) < 0.1] = 0.0  # no match
    return d


def test_pinhole_backprojection_formula_and_round_trip() -> None:
    cam = PinholeCamera(500.0, 480.0, 300.5, 210.25, 640, 420)
    depth = np.full((420, 640), 2.0, dtype=np.float32)
    p = backproject(depth, cam)
    v, u = 100, 37
    assert p[v, u] == pytest.approx([(u - 300.5) * 2.0 / 500.0, (v - 210.25) * 2.0 / 480.0, 2.0])
    uv = project(p.reshape(-1, 3), cam)
    vv, uu = np.mgrid[0:420, 0:640]
    assert np.abs(uv - np.stack([uu.ravel(), vv.ravel()], 1)).max() < 1e-3
    with pytest.raises(FusionInputError, match="640x420"):
        backproject(depth[:-1], cam)


@pytest.mark.parametrize("aspect", [1.0, 0.93])
def test_paper_q_equals_opencv_reproject(aspect: float) -> None:
    """The paper's Q (b, a, f; principal point 0) through our code and cv2.reprojectImageTo3D."""
    rng = np.random.default_rng(1)
    disp = _disparity(rng, 60, 80)
    Q = q_matrix(focal_px=700.0, cx=0.0, cy=0.0, baseline_m=0.063, aspect=aspect)  # ZED Mini baseline
    paper = np.array([[aspect, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 700.0], [0, 0, -1 / -0.063, 0]])
    assert np.allclose(Q, paper)  # eq. 1 with b = OpenCV's Tx = −baseline
    ref = cv2.reprojectImageTo3D(disp, Q.astype(np.float32))
    u, v = np.meshgrid(np.arange(80.0), np.arange(60.0))
    hom = np.einsum("ij,hwj->hwi", paper, np.stack([u, v, disp, np.ones_like(u)], axis=-1))  # eq. 1
    ok = disp > 0
    assert np.allclose(ref[ok], (hom[..., :3] / hom[..., 3:])[ok], rtol=1e-5, atol=0)


def test_rectified_q_from_stereo_rectify_equals_opencv_and_pinhole() -> None:
    """A Q built from a camera, and one from cv2.stereoRectify, both agree with OpenCV; depth is f·b/d."""
    rng = np.random.default_rng(2)
    cam = PinholeCamera(710.0, 700.0, 643.2, 361.7, 128, 72)
    disp = _disparity(rng, 72, 128)
    Q = q_from_camera(cam, baseline_m=0.063)
    ours = cv2.reprojectImageTo3D(disp, Q.astype(np.float32))
    ok = disp > 0
    z = depth_from_disparity(disp, Q)
    assert np.allclose(z[ok], 700.0 * 0.063 / disp[ok], rtol=1e-6)
    assert np.all(np.isnan(z[~ok]))
    # The same points through the pinhole model of `cam` at depth z (x uses fx, y uses fy).
    assert np.allclose(backproject(np.nan_to_num(z), cam)[ok], ours[ok], rtol=1e-5, atol=1e-6)

    K = np.array([[700.0, 0, 64.0], [0, 700.0, 36.0], [0, 0, 1]])
    _, _, _, _, Q_cv, _, _ = cv2.stereoRectify(
        K, np.zeros(5), K, np.zeros(5), (128, 72), np.eye(3), np.array([[-0.063], [0.0], [0.0]])
    )
    assert np.allclose(q_matrix(Q_cv[2, 3], -Q_cv[0, 3], -Q_cv[1, 3], 0.063), Q_cv, rtol=1e-9)


def test_bad_stereo_input_is_refused() -> None:
    with pytest.raises(FusionInputError, match="baseline"):
        q_matrix(700.0, 0.0, 0.0, 0.0)
    with pytest.raises(FusionInputError, match="4x4"):
        depth_from_disparity(np.ones((4, 4), np.float32), np.eye(3))
    with pytest.raises(FusionInputError, match="2-D"):
        depth_from_disparity(np.ones((4, 4, 2), np.float32), np.eye(4))
