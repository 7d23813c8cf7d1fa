"""Real spherical-harmonics colour of 3DGS, degree 0..3, in torch.

The constants and sign convention are those of the INRIA 3DGS code (`computeColorFromSH`) and
gsplat's `_torch_impl.py`: colour = 0.5 + Σ_l Σ_m c_lm · Y_lm(d), clamped at 0 (not at 1: the
final image is clipped when it is encoded), with d the unit direction from the camera centre to
the Gaussian's mean.
"""

from __future__ import annotations

import torch

from rf.scene.sh import SH_C0, sh_rest_terms  # one set of constants and formulas for numpy and torch


def sh_basis(dirs: torch.Tensor, degree: int) -> torch.Tensor:
    """(N, 3) unit directions → (N, (degree + 1)²) real SH basis values, INRIA ordering."""
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be 0..3, got {degree}")
    x, y, z = dirs.unbind(-1)  # each (N,)
    return torch.stack([torch.full_like(x, SH_C0), *sh_rest_terms(x, y, z, degree)], dim=-1)


def sh_to_rgb(coeffs: torch.Tensor, means: torch.Tensor, camera_position: torch.Tensor) -> torch.Tensor:
    """View-dependent colour.

    coeffs:          (N, (d + 1)², 3) SH coefficients, coefficient-major, RGB innermost (DC first).
    means:           (N, 3) Gaussian centres, same frame as `camera_position`.
    camera_position: (3,) camera centre.
    Returns (N, 3) RGB, clamped at 0 from below.
    """
    degree = round(coeffs.shape[1] ** 0.5) - 1
    dirs = means - camera_position  # (N, 3)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    basis = sh_basis(dirs, degree)  # (N, K)
    rgb = torch.einsum("nk,nkc->nc", basis, coeffs)  # (N, 3)
    return (rgb + 0.5).clamp_min(0.0)
