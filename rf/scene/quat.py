"""Vectorised quaternion helpers (wxyz, float32), as the 3DGS formats need them."""

from __future__ import annotations

import numpy as np


def quat_to_matrix(quats_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions wxyz → (N, 3, 3) rotation matrices, in the quaternions' dtype."""
    w, x, y, z = (quats_wxyz[:, i] for i in range(4))  # each (N,)
    R = np.empty((quats_wxyz.shape[0], 3, 3), dtype=quats_wxyz.dtype)  # (N, 3, 3)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    R[:, 0, 0] = 1 - 2 * (yy + zz)
    R[:, 0, 1] = 2 * (xy - wz)
    R[:, 0, 2] = 2 * (xz + wy)
    R[:, 1, 0] = 2 * (xy + wz)
    R[:, 1, 1] = 1 - 2 * (xx + zz)
    R[:, 1, 2] = 2 * (yz - wx)
    R[:, 2, 0] = 2 * (xz - wy)
    R[:, 2, 1] = 2 * (yz + wx)
    R[:, 2, 2] = 1 - 2 * (xx + yy)
    return R


def quat_multiply(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product `a ⊗ b` (rotation b first, then a); shapes broadcast over (..., 4)."""
    aw, av = a_wxyz[..., :1], a_wxyz[..., 1:]  # (..., 1), (..., 3)
    bw, bv = b_wxyz[..., :1], b_wxyz[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def normalize_quats(quats_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) → (N, 4) unit quaternions; a zero quaternion becomes the identity."""
    norm = np.linalg.norm(quats_wxyz, axis=-1, keepdims=True)  # (N, 1)
    identity = np.zeros_like(quats_wxyz)
    identity[..., 0] = 1
    return np.where(norm > 0, quats_wxyz / np.where(norm > 0, norm, 1), identity)
