"""World-aligned voxel down-sampling: one point per occupied voxel, without a hash table.

Shared by the live points (rf.fusion) and the scene's preview (rf.scene), so it sits below both.

A voxel is `floor(p / voxel_size)`; its three integer coordinates are packed into one int64 key.
Two cheap steps replace `np.unique` (an argsort, the slow part for ~10⁶ points; see
bench/bench_fusion.py):
1. Depth images are spatially coherent: in raster order, consecutive pixels mostly fall in the same
   voxel. Dropping every point whose key equals its predecessor's is one O(N) pass and removes most
   points; the survivors still contain, for every voxel, its first point in input order.
2. The survivors' keys are packed together with their input position (`key << b | position`) and
   sorted with one plain `np.sort` (SIMD-vectorised in NumPy ≥ 2): within a run of equal keys the
   smallest position comes first, so the first element of each run is the voxel's first point.
"""

from __future__ import annotations

import math

import numpy as np


class VoxelGridError(ValueError):
    """The points or the voxel size cannot be keyed: wrong shape, a non-positive size, or too many voxels."""


def voxel_keys(points: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """(N, 3) float32 points → (N,) int64 key of the voxel each lies in (equal key ⇔ same voxel).

    The grid is world-aligned (voxel boundaries at integer multiples of `voxel_size_m`), so a static
    surface seen in consecutive frames lands in the same voxels. (A plane lying exactly on a voxel
    face — a synthetic wall at a round coordinate — has its points split over two voxel layers:
    about twice the points on it, each still a point of the plane.)
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise VoxelGridError(f"points must be (N, 3), got shape {points.shape}")
    if not voxel_size_m > 0:
        raise VoxelGridError(f"voxel_size_m must be positive, not {voxel_size_m!r}")
    n = points.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    # Origin one voxel below the minimum, on the world grid: every local cell index is then >= 0, so
    # truncating to int equals floor, and no axis needs a sign bit. Column by column: reductions
    # along axis 0 of an (N, 3) array are strided and several times slower.
    cols = []
    for i in range(3):
        lo = math.floor(float(points[:, i].min()) / voxel_size_m) - 1.0
        cols.append((points[:, i] * np.float32(1.0 / voxel_size_m) - np.float32(lo)).astype(np.int64))  # (N,)
    extent = max(int(c.max()) for c in cols) + 1
    bits = max(1, extent.bit_length())
    if 3 * bits > 62:
        raise VoxelGridError(
            f"the cloud spans {extent} voxels of {voxel_size_m} m along one axis: too many to key in 64 bits"
        )
    return (cols[0] << (2 * bits)) | (cols[1] << bits) | cols[2]


def run_heads(keys: np.ndarray) -> np.ndarray:
    """(N,) keys → (R,) int64 positions where a run of equal consecutive keys starts."""
    n = keys.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    head = np.empty(n, dtype=bool)  # (N,)
    head[0] = True
    np.not_equal(keys[1:], keys[:-1], out=head[1:])
    return np.flatnonzero(head)


def group_by_key(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort (N,) int64 non-negative keys, stably → ((N,) int64 order, (M,) int64 group starts).

    `keys[order]` is ascending, equal keys keep their input order, and `starts` are the positions
    in `order` where each distinct key begins. One plain `np.sort` of `key << b | position`.
    """
    n = keys.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    pos_bits = max(1, int(n - 1).bit_length())
    key_bits = max(1, int(keys.max()).bit_length())
    if key_bits + pos_bits <= 63:
        packed = np.sort((keys << pos_bits) | np.arange(n, dtype=np.int64))  # (N,)
        sorted_keys = packed >> pos_bits
        order = packed & ((1 << pos_bits) - 1)
    else:  # too many bits to pack: a stable argsort
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
    first = np.empty(n, dtype=bool)
    first[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    return order, np.flatnonzero(first)


def first_per_key(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 non-negative keys → (M,) int64 positions of the first occurrence of each key.

    Ordered by key (spatially coherent), not by position.
    """
    order, starts = group_by_key(keys)
    return order[starts]


def voxel_first(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 non-negative keys → (M,) int64 positions of the first point of each distinct key.

    Drops repeats of the previous key first (for each voxel its first point survives), then sorts
    only the survivors. Ordered by key.
    """
    heads = run_heads(keys)  # (R,)
    return heads[first_per_key(keys[heads])]


def voxel_mean(keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(M, C) float32 mean of `values` (N, C) per distinct key of `keys` (N,), ordered by key.

    Only the runs of equal consecutive keys are sorted (`group_by_key`); each point then gets its
    voxel's id through its run, and the sums are `np.bincount`s (vectorised, unlike a `reduceat`
    over many tiny segments).
    """
    n = keys.shape[0]
    if n == 0:
        return np.empty((0, values.shape[1]), dtype=np.float32)
    heads = run_heads(keys)  # (R,)
    order, starts = group_by_key(keys[heads].astype(np.int64))  # runs sorted by voxel
    group_start = np.zeros(order.shape[0], dtype=np.int64)
    group_start[starts] = 1
    voxel_of_run = np.empty(order.shape[0], dtype=np.int64)
    voxel_of_run[order] = np.cumsum(group_start) - 1  # (R,) voxel id, ids ascending with key
    run_of_point = np.zeros(n, dtype=np.int64)
    run_of_point[heads] = 1
    ids = voxel_of_run[np.cumsum(run_of_point) - 1]  # (N,)
    m = starts.shape[0]
    counts = np.bincount(ids, minlength=m)  # (M,)
    means = np.empty((m, values.shape[1]), dtype=np.float32)
    for c in range(values.shape[1]):
        means[:, c] = np.bincount(ids, weights=values[:, c], minlength=m) / counts
    return means
