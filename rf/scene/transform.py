"""Apply a similarity `T_a_b` (e.g. `T_world_scene`) to every Gaussian of a scene in frame b.

    means       p' = s R p + t
    rotations   q' = q_R ⊗ q          (so the covariance becomes s² R Σ Rᵀ)
    log_scales  += log s
    SH 1..3     rotated with R (`rf.scene.sh.rotate_sh`): colour seen along R d afterwards equals
                colour seen along d before; DC and opacity are unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import viser.transforms as vtf

from rf.frames import Sim3
from rf.scene.gaussians import GaussianScene
from rf.scene.sh import rotate_sh


def transform_scene(scene: GaussianScene, T_a_b: Sim3) -> GaussianScene:
    """A new scene in frame a; `scene` is left unchanged."""
    if not (math.isfinite(T_a_b.scale) and T_a_b.scale > 0):
        raise ValueError(f"a similarity needs a positive finite scale, not {T_a_b.scale}")
    R = T_a_b.rotation.as_matrix()  # (3, 3) float64
    means = (T_a_b.scale * scene.means.astype(np.float64) @ R.T + T_a_b.translation).astype(np.float32)
    # Hamilton product q_R ⊗ q, broadcast over the N raw (not necessarily unit) quaternions.
    quats = (T_a_b.rotation @ vtf.SO3(scene.quats_wxyz)).wxyz.astype(np.float32)  # (N, 4)
    log_scales = (scene.log_scales + np.float32(math.log(T_a_b.scale))).astype(np.float32)
    sh_rest = rotate_sh(scene.sh_rest, R) if scene.sh_degree else scene.sh_rest.copy()
    return GaussianScene(means, log_scales, quats, scene.opacity_logits.copy(), scene.sh_dc.copy(), sh_rest)
