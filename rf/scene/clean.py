"""Clean-up operations on a scene; each returns a new scene and leaves its input unchanged."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rf.scene.gaussians import GaussianScene, sh_rest_count


def crop_box(scene: GaussianScene, box_min: np.ndarray, box_max: np.ndarray) -> GaussianScene:
    """Keep Gaussians whose centre lies inside the axis-aligned box [box_min, box_max] (scene metres)."""
    lo = np.asarray(box_min, dtype=np.float64)
    hi = np.asarray(box_max, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("crop box corners must be 3 finite numbers each")
    if np.any(lo > hi):
        raise ValueError(f"crop box min {lo.tolist()} exceeds max {hi.tolist()} on some axis")
    inside = np.all((scene.means >= lo) & (scene.means <= hi), axis=1)  # (N,)
    return scene.subset(inside)


def prune_opacity(scene: GaussianScene, min_opacity: float) -> GaussianScene:
    """Keep Gaussians with opacity ≥ `min_opacity` (in [0, 1], after the sigmoid)."""
    if not 0.0 <= min_opacity <= 1.0:
        raise ValueError(f"min opacity must be in [0, 1], not {min_opacity}")
    return scene.subset(scene.opacities >= min_opacity)


def floater_mask(scene: GaussianScene, k: int = 16, std_ratio: float = 2.0) -> np.ndarray:
    """(N,) bool, True for statistical outliers ("floaters").

    For each centre, the mean distance to its k nearest neighbours; a Gaussian is an outlier when
    that distance exceeds the mean over the scene by more than `std_ratio` standard deviations
    (the statistical outlier removal of PCL and Open3D).
    """
    if k < 1 or std_ratio <= 0:
        raise ValueError(f"need k ≥ 1 and std_ratio > 0, got k={k}, std_ratio={std_ratio}")
    n = scene.count
    if n <= k:
        return np.zeros(n, dtype=bool)
    tree = cKDTree(scene.means)
    dist, _ = tree.query(scene.means, k=k + 1, workers=-1)  # (N, k+1); column 0 is the point itself
    mean_dist = dist[:, 1:].mean(axis=1)  # (N,)
    return mean_dist > mean_dist.mean() + std_ratio * mean_dist.std()


def remove_floaters(scene: GaussianScene, k: int = 16, std_ratio: float = 2.0) -> GaussianScene:
    """Drop the statistical outliers of `floater_mask`."""
    return scene.subset(~floater_mask(scene, k, std_ratio))


def drop_sh(scene: GaussianScene, degree: int) -> GaussianScene:
    """Keep SH bands 0..`degree` (a scene of lower degree is returned as a copy)."""
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be 0..3, not {degree}")
    keep = sh_rest_count(min(degree, scene.sh_degree))
    return GaussianScene(
        scene.means.copy(), scene.log_scales.copy(), scene.quats_wxyz.copy(),
        scene.opacity_logits.copy(), scene.sh_dc.copy(), scene.sh_rest[:, :keep].copy(),
    )  # fmt: skip
