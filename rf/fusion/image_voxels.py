"""The fast path of the voxel step for a depth *image*: the first pixel of every occupied world voxel.

One JIT-compiled pass (numba) over the pixels in raster order does, per pixel: decode the depth
(u16 × scale or float32 metres; 0/NaN/±inf are "no reading"), apply the range limits, back-project
with the cached per-column/per-row ray factors, place in the world (T_world_camera 3×4, float64),
take the world voxel `floor(p · (1 / voxel))` and keep the pixel if its voxel is new. The result is
exactly "the first kept pixel, in raster order, of each voxel" — and its world point (float32).

Per row, a branch-free loop computes every pixel's packed voxel key into a row buffer; a second loop
drops a pixel whose key equals that of its left, upper-left, upper or upper-right neighbour (an
earlier pixel in the same voxel: it cannot be the first), and only the survivors (a few per voxel)
probe an open-addressing hash table (int64 keys, linear probing, Fibonacci hash). The table is a
per-thread scratch buffer (the pipeline fuses on its worker thread and `fuse()` on the caller's),
a power of two in size that doubles, and the frame is redone, when a frame fills more than half of
it; each frame empties only the slots it filled, so a frame never pays for clearing the table.

Output order: the voxels' first pixels in raster order (deterministic; tests and callers compare
sets, nothing downstream needs key order).

Keys: the voxel cell relative to a grid origin `lo` a whole number of voxels below the reach of the
range limit around the camera centre, so every cell index is ≥ 1 and three fit in 63 bits; the grid
stays aligned with the world's (boundaries at integer multiples of `voxel_size_m`).

JIT cost at start-up (`cache=True`, both depth dtypes; measured in fresh processes on the 2-core
dev machine, bench/results/fusion.json "jit_compile_s"): importing this module (numba included)
~0.5 s, then `warm_up()` ~2.0 s cold (empty cache: type inference + LLVM) or ~0.3 s warm (the cache
on disk). `FusionPipeline.start()` calls `warm_up()` before its worker runs: the cost is paid once
at server start-up, in the open, rather than by the first live frame (a 2 s stall there would
supersede frames and freeze the live view). `fuse()` alone compiles lazily on its first call.
numba writes its cache in `NUMBA_CACHE_DIR` if set and writable, else beside this module
(`__pycache__`), else in the per-user cache directory; where none can be written it would refuse
`cache=True` at import, so `rf.jit.jit` then compiles without a disk cache (a warning; cold cost per start).
"""

from __future__ import annotations

import functools
import logging
import math
import threading

import numpy as np

from rf.camera import PinholeCamera
from rf.jit import jit
from rf.fusion.camera_model import max_ray_norm
from rf.fusion.errors import FusionInputError

log = logging.getLogger(__name__)

_FIB = np.uint64(0x9E3779B97F4A7C15)  # 2⁶⁴ / golden ratio: multiplicative hashing
_MIN_TABLE_BITS = 16
_scratch = threading.local()  # .table (cap,) int64 all -1 between frames; per thread


@jit
def _first_pixels(
    depth: np.ndarray,  # (H, W) uint16 or float32
    integer_units: bool,  # depth is uint16: the range test is on the raw units
    lo_units: int,
    hi_units: int,
    min_m: np.float32,
    max_m: np.float32,
    scale: np.float32,
    rx: np.ndarray,  # (W,) float64 (u - cx) / fx
    ry: np.ndarray,  # (H,) float64 (v - cy) / fy
    T: np.ndarray,  # (3, 4) float64 T_world_camera
    inv_voxel: float,
    lo_cell: np.ndarray,  # (3,) int64 grid origin in cells
    bits: int,
    table: np.ndarray,  # (cap,) int64, all -1 on entry and on return
    table_bits: int,  # cap = 2 ** table_bits
    out_pixel: np.ndarray,  # (cap // 2,) int64
    out_point: np.ndarray,  # (cap // 2, 3) float32
    out_slot: np.ndarray,  # (cap // 2,) int64 table slots filled, to empty them afterwards
) -> tuple[int, int, int]:
    """→ (voxels M, or -1 when the table would be over half full; readings; kept pixels)."""
    H, W = depth.shape
    cap = table.shape[0]
    limit = cap // 2
    shift = np.uint64(64 - table_bits)
    mask = cap - 1
    # Locals, not array reads, in the row loop: numba gives LLVM no aliasing information, so reads
    # of T inside it would be redone after every store and keep the loop from vectorising.
    t00, t01, t02, t03 = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
    t10, t11, t12, t13 = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
    t20, t21, t22, t23 = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
    l0, l1, l2 = lo_cell[0], lo_cell[1], lo_cell[2]
    b1, b2 = bits, 2 * bits
    # Row key buffers, pixel u at u + 1, with a -1 sentinel column at each end so that every pixel
    # has a left and a right neighbour to compare with (a kept key is never -1).
    prev = np.full(W + 2, -1, dtype=np.int64)  # keys of the row above, -1 where not kept
    cur = np.full(W + 2, -1, dtype=np.int64)
    head = np.empty(W, dtype=np.bool_)  # may be the first pixel of its voxel
    m = 0
    readings = 0
    kept = 0
    for v in range(H):
        ryv = ry[v]
        row = depth[v]
        for u in range(W):  # branch-free (vectorised): keys of the whole row
            raw = row[u]
            d = np.float32(raw) * scale  # metres, float32 as `depth.depth_m_at`
            if integer_units:
                ok = (raw >= lo_units) & (raw <= hi_units)
                readings += raw != 0
            else:
                ok = (d >= min_m) & (d <= max_m)  # NaN compares False
                readings += (d > 0) & (d < np.inf)
            kept += ok
            z = np.float64(d) if ok else 0.0  # NaN/inf must not reach the integer cast
            x = rx[u] * z
            y = ryv * z
            c0 = np.int64(math.floor((t00 * x + t01 * y + t02 * z + t03) * inv_voxel)) - l0
            c1 = np.int64(math.floor((t10 * x + t11 * y + t12 * z + t13) * inv_voxel)) - l1
            c2 = np.int64(math.floor((t20 * x + t21 * y + t22 * z + t23) * inv_voxel)) - l2
            key = (c0 << b2) | (c1 << b1) | c2
            cur[u + 1] = key if ok else -1
        for u in range(W):  # branch-free (vectorised): kept, and unlike the four earlier neighbours
            k = cur[u + 1]
            head[u] = (k >= 0) & (k != cur[u]) & (k != prev[u]) & (k != prev[u + 1]) & (k != prev[u + 2])
        for u in range(W):
            if not head[u]:
                continue
            k = cur[u + 1]
            slot = np.int64((np.uint64(k) * _FIB) >> shift)
            while table[slot] != -1 and table[slot] != k:
                slot = (slot + 1) & mask
            if table[slot] == k:  # seen in an earlier row, or earlier in this one
                continue
            if m == limit:  # over half full: empty what this frame filled; the caller grows the table
                for i in range(m):
                    table[out_slot[i]] = -1
                return -1, readings, kept
            table[slot] = k
            out_slot[m] = slot
            out_pixel[m] = v * W + u
            z = np.float64(np.float32(row[u]) * scale)  # the same arithmetic as the key's
            x = rx[u] * z
            y = ryv * z
            out_point[m, 0] = np.float32(t00 * x + t01 * y + t02 * z + t03)
            out_point[m, 1] = np.float32(t10 * x + t11 * y + t12 * z + t13)
            out_point[m, 2] = np.float32(t20 * x + t21 * y + t22 * z + t23)
            m += 1
        prev, cur = cur, prev
    for i in range(m):
        table[out_slot[i]] = -1
    return m, readings, kept


@functools.lru_cache(maxsize=16)
def ray_axes(camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """((W,) float64 (u - cx)/fx, (H,) float64 (v - cy)/fy); read-only, cached per camera."""
    rx = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx
    ry = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def _table(bits: int) -> np.ndarray:
    table = getattr(_scratch, "table", None)
    if table is None or table.shape[0] < (1 << bits):
        table = np.full(1 << bits, -1, dtype=np.int64)
        _scratch.table = table
    return table


def first_pixel_per_voxel(
    depth: np.ndarray,
    scale_m: float,
    camera: PinholeCamera,
    T_world_camera: np.ndarray,
    voxel_size_m: float,
    min_range_m: float,
    max_range_m: float,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The first kept pixel (raster order) of each world voxel, and its world point.

    depth (H, W) uint16 or float (× scale_m metres; float64 is read as float32, as `depth_m_at`
    does), already checked; kept pixels have z in [min_range_m, max_range_m]; T_world_camera (4, 4).
    → ((M,) int64 flat pixel index in raster order, (M, 3) float32 world points, readings, kept).
    """
    # Two compiled variants only (C-contiguous uint16, float32): a float64 or strided image would
    # make numba compile another at its first frame, a multi-second stall on the live path.
    depth = np.ascontiguousarray(depth, dtype=np.uint16 if depth.dtype == np.uint16 else np.float32)
    H, W = depth.shape
    reach = math.ceil(max_range_m * max_ray_norm(camera) / voxel_size_m) + 1
    bits = (2 * reach + 3).bit_length()
    if 3 * bits > 63:
        raise FusionInputError(
            f"{max_range_m} m of range in {voxel_size_m} m voxels with this field of view: too many voxels to key in 64 bits"
        )
    T = np.ascontiguousarray(T_world_camera[:3, :4], dtype=np.float64)
    lo_cell = (np.floor(T[:, 3] / voxel_size_m) - reach).astype(np.int64)  # (3,)
    integer_units = depth.dtype == np.uint16
    # Range limits in depth units (as `depth.depth_mask`); a reading of 0 is "none", so lo ≥ 1.
    lo_units = max(1, math.ceil(min_range_m / scale_m - 1e-9))
    hi_units = min(65535, math.floor(max_range_m / scale_m + 1e-9))
    rx, ry = ray_axes(camera)
    table_bits = max(_MIN_TABLE_BITS, getattr(_scratch, "bits", 0))
    while True:
        table = _table(table_bits)[: 1 << table_bits]
        half = table.shape[0] // 2
        out_pixel = np.empty(half, dtype=np.int64)
        out_point = np.empty((half, 3), dtype=np.float32)
        out_slot = np.empty(half, dtype=np.int64)
        m, readings, kept = _first_pixels(
            depth, integer_units, lo_units, hi_units, np.float32(min_range_m), np.float32(max_range_m),
            np.float32(scale_m), rx, ry, T, 1.0 / voxel_size_m, lo_cell, bits, table, table_bits, out_pixel, out_point, out_slot,
        )
        if m >= 0:
            break
        table_bits += 1  # more voxels than half the table: double it
    _scratch.bits = table_bits
    return out_pixel[:m].copy(), out_point[:m].copy(), readings, kept


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel for both depth dtypes, on a tiny frame."""
    cam = PinholeCamera(4.0, 4.0, 1.5, 1.5, 4, 4)
    T = np.eye(4)
    for depth, scale in ((np.full((4, 4), 1000, np.uint16), 0.001), (np.ones((4, 4), np.float32), 1.0)):
        first_pixel_per_voxel(depth, scale, cam, T, 0.01, 0.1, 2.5)
