"""Thin a live cloud to a viewer's point budget, near field first.

The operator drives by what is close to the robot: the points within `near_m` of the camera are
kept at the fusion's own density as long as they fit. The far field is thinned first, on coarser
and coarser voxel grids (each step √2 the last, from `far_voxel_start_m`) until near + far fit.
Only when the near field alone exceeds the budget are the nearest points kept and the rest dropped.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rf.voxel import voxel_first, voxel_keys

MAX_FAR_VOXEL_M = 0.5


@dataclasses.dataclass(frozen=True)
class Thinned:
    keep: np.ndarray | None  # (K,) int64 indices into the cloud; None: every point
    far_voxel_m: float | None  # the far field's voxel edge; None: the far field was not thinned


def thin_near_first(
    points_world: np.ndarray,  # (N, 3) float32 metres
    camera_world: np.ndarray,  # (3,) the newest frame's camera centre, metres
    max_points: int,
    near_m: float,
    far_voxel_start_m: float,
) -> Thinned:
    n = len(points_world)
    if n <= max_points:
        return Thinned(None, None)
    dist = np.linalg.norm(points_world - np.asarray(camera_world, np.float32), axis=1)  # (N,)
    near = np.flatnonzero(dist <= near_m)
    if len(near) >= max_points:
        return Thinned(_nearest(dist, np.arange(n), max_points), MAX_FAR_VOXEL_M)  # nothing of the far field
    far = np.flatnonzero(dist > near_m)
    room = max_points - len(near)
    voxel_m = max(far_voxel_start_m, 1e-3)
    while True:
        kept = far[voxel_first(voxel_keys(points_world[far], voxel_m))]  # one point a voxel
        if len(kept) <= room:
            return Thinned(np.sort(np.concatenate([near, kept])), voxel_m)
        if voxel_m * np.sqrt(2.0) > MAX_FAR_VOXEL_M:
            return Thinned(np.sort(np.concatenate([near, _nearest(dist, kept, room)])), voxel_m)
        voxel_m *= np.sqrt(2.0)


def _nearest(dist: np.ndarray, candidates: np.ndarray, k: int) -> np.ndarray:
    """The `k` candidates (indices into `dist`) closest to the camera."""
    if len(candidates) <= k:
        return candidates
    return candidates[np.argpartition(dist[candidates], k - 1)[:k]]


def thin_for_view(cloud, max_points: int, near_m: float, far_voxel_start_m: float) -> Thinned:
    """`thin_near_first` of a `LiveCloud`, near its newest frame's camera."""
    camera_world = np.asarray(cloud.T_world_camera.translation(), np.float32)  # (3,)
    return thin_near_first(cloud.points_world, camera_world, max_points, near_m, far_voxel_start_m)
