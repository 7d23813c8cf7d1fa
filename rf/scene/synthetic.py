"""Random scenes with plausible 3DGS statistics, for tests and benchmarks (no file needed)."""

from __future__ import annotations

import numpy as np

from rf.scene.gaussians import GaussianScene, sh_rest_count


def random_scene(count: int, sh_degree: int = 3, seed: int = 0, extent_m: float = 2.0) -> GaussianScene:
    """`count` Gaussians in a cube of side `extent_m` around the origin, SH of `sh_degree`."""
    rng = np.random.default_rng(seed)
    f32 = np.float32
    return GaussianScene(
        means=rng.uniform(-extent_m / 2, extent_m / 2, (count, 3)).astype(f32),
        log_scales=rng.normal(-4.5, 0.8, (count, 3)).astype(f32),  # ~1 cm, as trained scenes
        quats_wxyz=rng.normal(size=(count, 4)).astype(f32),  # not unit, as stored by trainers
        opacity_logits=rng.normal(0.0, 2.0, count).astype(f32),
        sh_dc=rng.normal(0.0, 0.8, (count, 3)).astype(f32),
        sh_rest=rng.normal(0.0, 0.1, (count, sh_rest_count(sh_degree), 3)).astype(f32),
    )
