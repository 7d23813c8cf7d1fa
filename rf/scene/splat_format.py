"""antimatter15's `.splat`: 32 bytes a Gaussian, no header, DC colour only.

Row layout (little-endian): position 3×f32, linear scale 3×f32 (standard deviations), colour
RGBA 4×u8 (RGB = 255·(0.5 + SH_C0·f_dc) clipped, A = 255·sigmoid(opacity)), rotation wxyz 4×u8
as `(u − 128) / 128` of the normalised quaternion.
"""

from __future__ import annotations

import os
from typing import BinaryIO

import numpy as np

from rf.scene.errors import SceneFileError
from rf.scene.gaussians import SH_C0, GaussianScene

SPLAT_DTYPE = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)])
assert SPLAT_DTYPE.itemsize == 32


def read_splat(path: str | os.PathLike[str]) -> GaussianScene:
    size = os.path.getsize(path)
    if size == 0:
        raise SceneFileError(path, "empty .splat file")
    if size % SPLAT_DTYPE.itemsize:
        raise SceneFileError(
            path, f"truncated or not a .splat file: {size} bytes is not a whole number of 32-byte Gaussians"
        )
    rows = np.fromfile(path, dtype=SPLAT_DTYPE)
    scales = rows["scale"]
    if not np.all(scales > 0) or not np.all(np.isfinite(rows["position"])):
        raise SceneFileError(path, "corrupt .splat: non-positive scales or non-finite positions")
    rgba = rows["rgba"].astype(np.float32) / 255.0  # (N, 4)
    alpha = np.clip(rgba[:, 3], 0.5 / 255, 1 - 0.5 / 255)  # half a step in from 0 and 1: finite logit
    return GaussianScene(
        means=rows["position"].astype(np.float32),
        log_scales=np.log(scales).astype(np.float32),
        quats_wxyz=((rows["rot"].astype(np.float32) - 128.0) / 128.0),
        opacity_logits=np.log(alpha / (1 - alpha)).astype(np.float32),
        sh_dc=((rgba[:, :3] - 0.5) / np.float32(SH_C0)).astype(np.float32),
        sh_rest=np.zeros((len(rows), 0, 3), np.float32),
    )


def write_splat(scene: GaussianScene, f: BinaryIO) -> None:
    """Write DC colour only; higher SH bands have no place in the format and are dropped."""
    rows = np.empty(scene.count, dtype=SPLAT_DTYPE)
    rows["position"] = scene.means
    rows["scale"] = scene.scales
    rgba = np.concatenate([scene.rgb, scene.opacities[:, None]], axis=1)  # (N, 4) in [0, 1]
    rows["rgba"] = np.clip(np.round(rgba * 255.0), 0, 255).astype(np.uint8)
    rows["rot"] = np.clip(np.round(scene.unit_quats_wxyz * 128.0 + 128.0), 0, 255).astype(np.uint8)
    f.write(rows.tobytes())
