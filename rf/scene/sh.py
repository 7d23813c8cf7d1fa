"""Real spherical harmonics in the 3DGS convention (numpy), and their rotation.

Colour seen along a unit direction d (from the camera towards the Gaussian):
    rgb(d) = max(0, 0.5 + SH_C0·dc + Σ_k rest_k · Y_k(d))
with the graphdeco-inria constants and signs (`Y_1 = -C1·y, C1·z, -C1·x`, ...).

Rotating the frame by R maps the colour field to rgb'(R d) = rgb(d). Each band l is closed under
rotation: Y_l(R d) = D_l(R) Y_l(d) with D_l orthogonal, so the coefficients become D_l · c_l.
D_l is found by least squares on a fixed set of directions (exact up to float rounding, since
the band spans the space); one (2l+1)² matrix per band, applied to all N Gaussians at once.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

from rf.scene.gaussians import SH_C0

SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)  # fmt: skip

ArrayT = TypeVar("ArrayT")  # np.ndarray or torch.Tensor


def sh_rest_terms(x: ArrayT, y: ArrayT, z: ArrayT, degree: int) -> list[ArrayT]:
    """Values of the SH basis of bands 1..degree at unit directions (x, y, z), as a list.

    Arithmetic only, so the same formulas serve numpy arrays (here) and torch tensors
    (`rf.render.sh`); each entry has the shape of `x`, and the caller stacks them.
    """
    out = []
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * x * z,
                SH_C2[4] * (xx - yy)]  # fmt: skip
    if degree >= 3:
        out += [SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z, SH_C3[2] * y * (4 * zz - xx - yy),
                SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
                SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy)]  # fmt: skip
    return out


def sh_rest_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """(M, 3) unit directions → (M, (degree+1)² − 1) values of the SH basis of bands 1..degree."""
    out = sh_rest_terms(dirs[..., 0], dirs[..., 1], dirs[..., 2], degree)
    if not out:
        return np.zeros(dirs.shape[:-1] + (0,), dtype=dirs.dtype)
    return np.stack(out, axis=-1)


def eval_sh(sh_dc: np.ndarray, sh_rest: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """View-dependent colour: sh_dc (N, 3), sh_rest (N, K, 3), dirs (N, 3) or (3,) unit → (N, 3).

    Follows the 3DGS renderer: 0.5 offset, clamped at 0 (not at 1).
    """
    degree = int(round(np.sqrt(sh_rest.shape[1] + 1))) - 1
    d = np.broadcast_to(np.asarray(dirs, dtype=np.float64), (sh_dc.shape[0], 3))
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    basis = sh_rest_basis(d, degree)  # (N, K)
    rgb = 0.5 + SH_C0 * sh_dc + np.einsum("nk,nkc->nc", basis, sh_rest)
    return np.maximum(rgb, 0.0).astype(np.float32)


def _fibonacci_sphere(count: int) -> np.ndarray:
    """(count, 3) well-spread unit directions (deterministic)."""
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    r = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


_SAMPLE_DIRS = _fibonacci_sphere(64)  # ≥ 7 directions per band are needed; 64 keeps the fit well posed


def band_slices(degree: int) -> list[slice]:
    """Positions of bands 1..degree inside `sh_rest`'s K axis: [0:3], [3:8], [8:15]."""
    return [slice(l * l - 1, (l + 1) * (l + 1) - 1) for l in range(1, degree + 1)]


def sh_rotation_matrices(R: np.ndarray, degree: int) -> list[np.ndarray]:
    """D_l (2l+1, 2l+1) float64 for l = 1..degree such that Y_l(R d) = D_l Y_l(d)."""
    R = np.asarray(R, dtype=np.float64)
    before = sh_rest_basis(_SAMPLE_DIRS, degree)  # (M, K)
    after = sh_rest_basis(_SAMPLE_DIRS @ R.T, degree)  # (M, K) basis at R d
    out = []
    for band in band_slices(degree):
        # after = before · Dᵀ  →  Dᵀ = lstsq(before, after)
        D_T, *_ = np.linalg.lstsq(before[:, band], after[:, band], rcond=None)
        out.append(D_T.T)
    return out


def rotate_sh(sh_rest: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, K, 3) coefficients in frame b → (N, K, 3) in frame a, for directions d_a = R d_b."""
    degree = int(round(np.sqrt(sh_rest.shape[1] + 1))) - 1
    out = np.empty_like(sh_rest)
    for band, D in zip(band_slices(degree), sh_rotation_matrices(R, degree)):
        out[:, band, :] = np.einsum("ij,njc->nic", D.astype(sh_rest.dtype), sh_rest[:, band, :])
    return out
