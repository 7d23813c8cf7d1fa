"""The fast path of the voxel step for a depth *image*: the first pixel of every occupied voxel.

Instead of back-projecting every pixel to an (N, 3) array, the world-voxel key of every pixel is
computed in image layout, one axis at a time: for a pixel (u, v) with ray r = (rx(u), ry(v), 1),
the world direction's axis i is `R[i,0]·rx(u) + (R[i,1]·ry(v) + R[i,2])` — an outer sum of a row
vector and a column vector — so axis i in voxel units is `z · outer_sum + offset`, a few passes
over a contiguous float32 plane, truncated straight into an integer plane.

Neighbouring pixels mostly share a voxel. A pixel whose key equals that of its left, upper-left,
upper or upper-right neighbour cannot be the first (in raster order) pixel of its voxel, so it is
dropped before any sorting; only the survivors (a few per voxel) go through the packed sort of
`voxel.first_per_key`. The result is exactly "the first pixel in raster order of each voxel".

The image is processed in bands of rows (each band's arrays stay in cache), on `threads` threads:
NumPy releases the GIL inside its loops, so bands run in parallel.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
import threading

import numpy as np

from rf.camera import PinholeCamera
from rf.fusion import voxel
from rf.fusion.camera_model import max_ray_norm

_BAND_ROWS = 60  # 60 × 1280 px: ~300 KB per float32 plane, so a band's planes stay in L2
_pools: dict[int, concurrent.futures.ThreadPoolExecutor] = {}
_pools_lock = threading.Lock()


def _pool(threads: int) -> concurrent.futures.ThreadPoolExecutor:
    with _pools_lock:
        if threads not in _pools:
            _pools[threads] = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="fusion-band")
        return _pools[threads]


@functools.lru_cache(maxsize=16)
def _ray_axes(camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """((W,) float64 (u - cx)/fx, (H,) float64 (v - cy)/fy)."""
    return (
        (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx,
        (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy,
    )


def first_pixel_per_voxel(
    depth: np.ndarray,
    keep: np.ndarray,
    scale_m: float,
    camera: PinholeCamera,
    T_world_camera: np.ndarray,
    voxel_size_m: float,
    max_range_m: float,
    threads: int = 1,
) -> np.ndarray:
    """(M,) int64 flat index of the first kept pixel of each world voxel, ordered by voxel key.

    depth (H, W) u16/float, keep (H, W) bool (readings within range, all with z <= max_range_m),
    T_world_camera (4, 4) float64.
    """
    return voxel_key_image(depth, keep, scale_m, camera, T_world_camera, voxel_size_m, max_range_m, threads)[1]


def voxel_key_image(
    depth: np.ndarray,
    keep: np.ndarray,
    scale_m: float,
    camera: PinholeCamera,
    T_world_camera: np.ndarray,
    voxel_size_m: float,
    max_range_m: float,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """((H, W) int32|int64 voxel key per pixel, -1 where not kept; (M,) first pixel per voxel).

    See `first_pixel_per_voxel`; the key image lets a caller find every pixel's voxel.
    """
    H, W = depth.shape
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    # Every kept point lies within `reach` voxels of the camera centre; put the local grid origin
    # `lo` a whole number of voxels below that box, so every kept point's cell index is >= 1 (cast
    # = floor) and the grid stays aligned with the world's.
    reach = math.ceil(max_range_m * max_ray_norm(camera) / voxel_size_m) + 1
    lo = np.floor(t / voxel_size_m) - reach  # (3,) cells
    bits = (2 * reach + 3).bit_length()
    key_dtype = np.int32 if 3 * bits <= 31 else np.int64
    rx, ry = _ray_axes(camera)
    col = [(R[i, 1] * ry + R[i, 2]).astype(np.float32) for i in range(3)]  # (H,) per axis
    row = [(R[i, 0] * rx).astype(np.float32) for i in range(3)]  # (W,) per axis
    offset = [np.float32(t[i] / voxel_size_m - lo[i]) for i in range(3)]  # camera centre − origin
    z_scale = np.float32(scale_m / voxel_size_m)
    key = np.empty((H, W), dtype=key_dtype)  # voxel key per pixel, -1 where not kept
    head = np.empty((H, W), dtype=bool)  # may be the first pixel of its voxel

    def keys_of_band(r0: int) -> None:
        r1 = min(H, r0 + _BAND_ROWS)
        z = np.multiply(depth[r0:r1], z_scale, dtype=np.float32)  # (h, W) depth in voxels
        if depth.dtype != np.uint16:
            z[~keep[r0:r1]] = 0.0  # NaN/inf would not survive the integer cast
        plane = np.empty_like(z)
        cell = np.empty(z.shape, dtype=key_dtype)
        kb = key[r0:r1]
        for i in range(3):
            np.add.outer(col[i][r0:r1], row[i], out=plane)  # (h, W) world axis i of the ray
            plane *= z
            if i == 0:
                np.add(plane, offset[i], out=kb, casting="unsafe")
            else:
                np.add(plane, offset[i], out=cell, casting="unsafe")
                kb <<= bits
                kb |= cell
        np.copyto(kb, -1, where=~keep[r0:r1])  # kept keys are >= 0: never equal to a dropped pixel's

    def heads_of_band(r0: int) -> np.ndarray:
        r1 = min(H, r0 + _BAND_ROWS)
        kb, hb = key[r0:r1], head[r0:r1]
        np.copyto(hb, keep[r0:r1])
        hb[:, 1:] &= kb[:, 1:] != kb[:, :-1]  # left
        a = max(r0, 1)  # first row with a row above
        if a < r1:
            up, cur, h = key[a - 1 : r1 - 1], key[a:r1], hb[a - r0 :]
            h &= cur != up  # up
            h[:, 1:] &= cur[:, 1:] != up[:, :-1]  # up-left
            h[:, :-1] &= cur[:, :-1] != up[:, 1:]  # up-right
        return np.flatnonzero(hb) + r0 * W

    starts = range(0, H, _BAND_ROWS)
    if threads > 1 and len(starts) > 1:
        pool = _pool(threads)
        list(pool.map(keys_of_band, starts))  # all keys first: a band's heads read the row above it
        candidates = np.concatenate(list(pool.map(heads_of_band, starts)))
    else:
        for r0 in starts:
            keys_of_band(r0)
        candidates = np.concatenate([heads_of_band(r0) for r0 in starts])  # (C,) raster order
    if candidates.shape[0] == 0:
        return key, candidates
    keys = key.reshape(-1)[candidates].astype(np.int64)  # (C,)
    return key, candidates[voxel.first_per_key(keys)]
