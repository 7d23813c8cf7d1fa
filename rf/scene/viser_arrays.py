"""The arrays viser's `add_gaussian_splats` takes, computed for all Gaussians at once."""

from __future__ import annotations

import dataclasses

import numpy as np

from rf.scene.gaussians import GaussianScene
from rf.scene.quat import rotation_entries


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


def preview(splats: ViserSplats, count: int) -> ViserSplats:
    """The `count` most important Gaussians (`importance`), in their original order: the scene
    as a slow link can carry it in a second or two, shown until the whole one has arrived."""
    if count >= len(splats):
        return splats
    keep = np.sort(np.argpartition(-importance(splats), count)[:count])  # (count,)
    return ViserSplats(splats.centers[keep], splats.covariances[keep], splats.rgbs[keep], splats.opacities[keep])
