"""Depth and disparity images → points in the camera optical frame (x right, y down, z forward).

Pinhole: `z = depth`, `x = (u - cx) z / fx`, `y = (v - cy) z / fy`, pixel centres at integer (u, v).
The per-pixel ray `[(u - cx)/fx, (v - cy)/fy, 1]` depends only on the camera, so it is computed
once per camera and cached: a frame then costs one multiply per coordinate.

Raw stereo: a disparity image goes through the 4×4 reprojection matrix Q (the paper's eq. 1; the
matrix `cv2.stereoRectify` returns): `[X Y Z W]ᵀ = Q [u v d 1]ᵀ`, point = (X/W, Y/W, Z/W) — which
`cv2.reprojectImageTo3D(disparity, Q)` computes; `depth_from_disparity` gives the depth image the
fusion pipeline takes.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from rf.camera import PinholeCamera
from rf.fusion.errors import FusionInputError


@functools.lru_cache(maxsize=16)
def ray_grid(camera: PinholeCamera) -> np.ndarray:
    """(H·W, 3) float32 rays `[(u - cx)/fx, (v - cy)/fy, 1]` in raster order; read-only, cached."""
    u = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx  # (W,)
    v = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy  # (H,)
    rays = np.empty((camera.height, camera.width, 3), dtype=np.float32)
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    rays = rays.reshape(-1, 3)
    rays.setflags(write=False)
    return rays


@functools.lru_cache(maxsize=16)
def max_ray_norm(camera: PinholeCamera) -> float:
    """Longest ray of the grid (a corner pixel): a point at depth z lies within z·this of the camera."""
    du = max(abs(-camera.cx), abs(camera.width - 1 - camera.cx)) / camera.fx
    dv = max(abs(-camera.cy), abs(camera.height - 1 - camera.cy)) / camera.fy
    return math.sqrt(1.0 + du * du + dv * dv)


def backproject(depth_m: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(H, W) float depth in metres → (H, W, 3) float32 camera-frame points (no filtering)."""
    depth_m = np.asarray(depth_m)
    if depth_m.shape != (camera.height, camera.width):
        raise FusionInputError(
            f"depth is {depth_m.shape[::-1] if depth_m.ndim == 2 else depth_m.shape}, camera is "
            f"{camera.width}x{camera.height}"
        )
    rays = ray_grid(camera).reshape(camera.height, camera.width, 3)
    return rays * depth_m.astype(np.float32, copy=False)[..., None]


def project(points_camera: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(N, 3) camera-frame points → (N, 2) float64 pixel coordinates (u, v); z must be positive."""
    p = np.asarray(points_camera, dtype=np.float64)
    return np.stack([camera.fx * p[:, 0] / p[:, 2] + camera.cx, camera.fy * p[:, 1] / p[:, 2] + camera.cy], axis=1)


def q_matrix(
    focal_px: float,
    cx: float,
    cy: float,
    baseline_m: float,
    aspect: float = 1.0,
    cx_right: float | None = None,
) -> np.ndarray:
    """(4, 4) float64 reprojection matrix Q of a rectified stereo pair, OpenCV's layout.

    `focal_px` is the rectified focal length f (= fy), `aspect` a = fy/fx (the paper's a), `baseline_m`
    the distance between the two camera centres (positive: the right camera sits at +x of the left,
    i.e. OpenCV's Tx = -baseline_m), `cx_right` the right principal point (defaults to `cx`, as
    `stereoRectify` gives with CALIB_ZERO_DISPARITY). With cx = cy = 0 this is exactly the paper's
    eq. 1 with b = Tx:
        [[a, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, f], [0, 0, -1/b, 0]].
    """
    for name, value in (("focal_px", focal_px), ("cx", cx), ("cy", cy), ("baseline_m", baseline_m), ("aspect", aspect)):
        if not math.isfinite(value):
            raise FusionInputError(f"{name} must be finite, not {value!r}")
    if focal_px <= 0 or aspect <= 0:
        raise FusionInputError(f"focal_px and aspect must be positive, got {focal_px}, {aspect}")
    if baseline_m == 0:
        raise FusionInputError("baseline_m must be non-zero")
    cx_r = cx if cx_right is None else float(cx_right)
    Tx = -float(baseline_m)
    return np.array(
        [
            [aspect, 0.0, 0.0, -aspect * cx],
            [0.0, 1.0, 0.0, -cy],
            [0.0, 0.0, 0.0, focal_px],
            [0.0, 0.0, -1.0 / Tx, (cx - cx_r) / Tx],
        ]
    )


def q_from_camera(camera: PinholeCamera, baseline_m: float) -> np.ndarray:
    """Q of a rectified pair whose left camera is `camera` (f = fy, a = fy/fx)."""
    return q_matrix(camera.fy, camera.cx, camera.cy, baseline_m, aspect=camera.fy / camera.fx)


def _check_q(Q: np.ndarray) -> np.ndarray:
    Q = np.asarray(Q, dtype=np.float64)
    if Q.shape != (4, 4) or not np.all(np.isfinite(Q)):
        raise FusionInputError(f"Q must be a finite 4x4 matrix, got shape {Q.shape}")
    return Q


def depth_from_disparity(disparity_px: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(H, W) disparity → (H, W) float32 depth z in metres; NaN where there is no reading.

    For a rectified pair (Q's first two rows affine in u, v only) z depends on the disparity alone,
    so a stereo link can hand the result to `FusionPipeline` as an ordinary depth frame.
    """
    d = np.asarray(disparity_px)
    if d.ndim != 2 or d.dtype.kind not in "fiu":
        raise FusionInputError(f"disparity must be a 2-D numeric image, got shape {d.shape} dtype {d.dtype}")
    Q = _check_q(Q)
    if np.any(Q[2, :3] != 0) or np.any(Q[3, :2] != 0):
        raise FusionInputError("Q is not a rectified-stereo reprojection matrix (z must depend on disparity only)")
    d = d.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = Q[2, 3] / (Q[3, 2] * d + Q[3, 3])
    z[~np.isfinite(z) | (z <= 0) | ~np.isfinite(d) | (d <= 0)] = np.nan
    return z.astype(np.float32)
