"""The arrays viser's `add_gaussian_splats` takes, computed for all Gaussians at once."""

from __future__ import annotations

import dataclasses

import numpy as np

from rf.scene.gaussians import GaussianScene
from rf.scene.quat import quat_to_matrix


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
    R = quat_to_matrix(scene.unit_quats_wxyz)  # (N, 3, 3)
    M = R * scene.scales[:, None, :]  # (N, 3, 3) = R S: column j scaled by s_j
    return np.matmul(M, M.transpose(0, 2, 1))  # (N, 3, 3)


def to_viser(scene: GaussianScene) -> ViserSplats:
    """View-independent (DC) colour: viser draws no higher SH bands."""
    return ViserSplats(
        centers=np.ascontiguousarray(scene.means, dtype=np.float32),
        covariances=covariances(scene),
        rgbs=scene.rgb.astype(np.float32),
        opacities=scene.opacities[:, None],
    )
