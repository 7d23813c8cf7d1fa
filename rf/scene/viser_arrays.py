"""The arrays viser's `add_gaussian_splats` takes, computed for all Gaussians at once."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from rf.scene.gaussians import GaussianScene
from rf.scene.quat import rotation_entries
from rf.voxel import VoxelGridError, voxel_keys

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class ViserSplats:
    """centers (N, 3), covariances (N, 3, 3), rgbs (N, 3) in [0, 1], opacities (N, 1); float32."""

    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return int(self.centers.shape[0])


def covariances(scene: GaussianScene) -> np.ndarray:
    """(N, 3, 3) float32 Σ = R S Sᵀ Rᵀ in the scene's frame (metres²)."""
    R = rotation_entries(scene.unit_quats_wxyz)  # 3×3 of (N,)
    s = np.ascontiguousarray(scene.scales.T)  # (3, N)
    M = [[R[i][j] * s[j] for j in range(3)] for i in range(3)]  # R S, entry by entry
    out = np.empty((scene.count, 3, 3), np.float32)
    for i in range(3):
        for k in range(i, 3):  # Σ is symmetric: six distinct entries
            out[:, i, k] = M[i][0] * M[k][0] + M[i][1] * M[k][1] + M[i][2] * M[k][2]
            out[:, k, i] = out[:, i, k]
    return out


def to_viser(scene: GaussianScene) -> ViserSplats:
    """View-independent (DC) colour: viser draws no higher SH bands."""
    return ViserSplats(
        centers=np.ascontiguousarray(scene.means, dtype=np.float32),
        covariances=covariances(scene),
        rgbs=scene.rgb.astype(np.float32),
        opacities=scene.opacities[:, None],
    )


def importance(splats: ViserSplats) -> np.ndarray:
    """(N,) float64 opacity × volume (∝ √det Σ): how much of the picture each Gaussian makes."""
    det = np.linalg.det(splats.covariances.astype(np.float64))  # (N,) m⁶
    return splats.opacities[:, 0].astype(np.float64) * np.sqrt(np.clip(det, 0.0, None))


MAX_GROWTH = 16.0  # most Gaussians one preview Gaussian stands for (its covariance × that: 4× its size)


def preview(splats: ViserSplats, count: int) -> ViserSplats:
    """The scene in about `count` Gaussians (at most `count`), shown until the whole one arrives.

    Most important alone (`importance`) would be the room's large wall splats and nothing of what
    is in it. So: a voxel grid sized to have about `count` occupied voxels; from each, its most
    important Gaussian, grown to cover the surface of the k it stands for (covariance × k: a
    surface's k splats spread over about k times one's area)."""
    if count >= len(splats):
        return splats
    try:
        keep, growth = preview_selection(splats, count)
    except VoxelGridError as exc:  # floaters kilometres out: too spread out for a voxel key
        log.warning("no scene preview: %s", exc)
        return splats
    return ViserSplats(splats.centers[keep], splats.covariances[keep] * growth[:, None, None],
                       splats.rgbs[keep], splats.opacities[keep])


def preview_selection(splats: ViserSplats, count: int) -> tuple[np.ndarray, np.ndarray]:
    """`preview`'s choice: (M,) int64 indices of the kept Gaussians, ascending, and (M,) float32
    the factor each one's covariance grows by; M ≤ count."""
    centres = splats.centers  # (N, 3) float32
    voxel_m = float(np.ptp(centres, axis=0).max()) / math.sqrt(count)  # a surface: voxels ∝ 1/size²
    for _ in range(20):
        voxel_of, occupied = _voxels(centres, voxel_m)
        if occupied <= count and (occupied > 0.9 * count or occupied == len(splats)):
            break
        voxel_m *= math.sqrt(occupied / count) if occupied > count else 0.97 * math.sqrt(occupied / count)
    # Sort by voxel, most important first within each: the first of each run is its voxel's pick.
    order = np.lexsort((-importance(splats), voxel_of))  # (N,)
    first = np.ones(order.shape[0], dtype=bool)
    first[1:] = voxel_of[order[1:]] != voxel_of[order[:-1]]
    keep = np.sort(order[first])  # (M,) M = occupied voxels
    growth = np.minimum(np.bincount(voxel_of)[voxel_of[keep]], MAX_GROWTH).astype(np.float32)  # (M,)
    return keep, growth


def _voxels(centres: np.ndarray, voxel_m: float) -> tuple[np.ndarray, int]:
    """(N,) int64 voxel index of each centre (0..M-1) on a `voxel_m` grid, and M."""
    _, voxel_of = np.unique(voxel_keys(centres, voxel_m), return_inverse=True)
    return voxel_of, int(voxel_of.max()) + 1
