"""Vectorised quaternion helpers (wxyz, float32), as the 3DGS formats need them."""

from __future__ import annotations

import numpy as np


def rotation_entries(quats_wxyz: np.ndarray) -> list[list[np.ndarray]]:
    """(N, 4) unit quaternions wxyz → R as a 3×3 nested list of contiguous (N,) arrays.

    Entry-wise arrays keep every later product contiguous, which is several times faster than
    batched (N, 3, 3) matmuls for 3×3 blocks.
    """
    w, x, y, z = np.ascontiguousarray(quats_wxyz.T)  # each (N,)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]

