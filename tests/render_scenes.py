"""Small hand-made Gaussian scenes for the renderer's tests."""

from __future__ import annotations

import numpy as np

from rf.scene.gaussians import SH_C0, GaussianScene


def gaussians(
    means: list[list[float]] | np.ndarray,
    sigmas_m: list[list[float]] | np.ndarray,
    opacities: list[float] | np.ndarray,
    rgb: list[list[float]] | np.ndarray,
    sh_rest: np.ndarray | None = None,
) -> GaussianScene:
    """Axis-aligned Gaussians with given per-axis standard deviations, opacities and DC colours."""
    means = np.asarray(means, np.float32)
    n = means.shape[0]
    op = np.asarray(opacities, np.float64)
    return GaussianScene(
        means=means,
        log_scales=np.log(np.broadcast_to(np.asarray(sigmas_m, np.float32), (n, 3))).astype(np.float32),
        quats_wxyz=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
        opacity_logits=np.log(op / (1 - op)).astype(np.float32),
        sh_dc=((np.asarray(rgb, np.float32) - 0.5) / SH_C0).astype(np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32) if sh_rest is None else sh_rest.astype(np.float32),
    )


def wall(x_m: float = 2.0, half_width_m: float = 1.5, half_height_m: float = 1.0, rgb=(0.2, 0.6, 0.9)) -> GaussianScene:
    """An opaque wall of flat splats in the plane x = x_m (world), facing the origin."""
    ys = np.arange(-half_width_m, half_width_m + 1e-9, 0.05)
    zs = np.arange(-half_height_m, half_height_m + 1e-9, 0.05)
    yy, zz = np.meshgrid(ys, zs, indexing="ij")
    means = np.stack([np.full(yy.size, x_m), yy.ravel(), zz.ravel()], axis=1)
    n = means.shape[0]
    return gaussians(means, [[0.004, 0.04, 0.04]] * n, [0.95] * n, [list(rgb)] * n)
