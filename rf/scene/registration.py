"""Register a scene to the world from point pairs: Umeyama's closed-form similarity (with scale).

Umeyama, "Least-squares estimation of transformation parameters between two point patterns",
IEEE TPAMI 13(4), 1991: minimises Σ |w_i − (s R p_i + t)|² over s > 0, R ∈ SO(3) (reflections are
excluded by the sign fix on the smallest singular value), t ∈ R³.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import viser.transforms as vtf

from rf.frames import Sim3

# Points whose second principal spread is below this fraction of the first are taken as collinear:
# the rotation about their line is then undetermined.
COLLINEAR_RATIO = 1e-3


class RegistrationError(ValueError):
    """Pairs from which no similarity can be determined (too few, collinear, mismatched, NaN)."""


@dataclasses.dataclass(frozen=True)
class RegistrationResult:
    T_world_scene: Sim3
    rms_m: float  # root-mean-square residual, world metres
    residuals_m: np.ndarray  # (N,) |T_world_scene · p_scene − p_world|, world metres


def _check_spread(points: np.ndarray, name: str) -> None:
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)  # (3,)
    if sv[0] <= 1e-12 or sv[1] < COLLINEAR_RATIO * sv[0]:
        raise RegistrationError(f"the {name} points are collinear (or coincident): rotation about their line is undetermined")


def register_points(scene_points: np.ndarray, world_points: np.ndarray) -> RegistrationResult:
    """`T_world_scene` from N ≥ 3 non-collinear pairs: scene_points (N, 3) ↔ world_points (N, 3)."""
    p = np.asarray(scene_points, dtype=np.float64)
    w = np.asarray(world_points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape != w.shape:
        raise RegistrationError(f"expected two (N, 3) arrays of pairs, got {p.shape} and {w.shape}")
    if p.shape[0] < 3:
        raise RegistrationError(f"at least 3 point pairs are needed, got {p.shape[0]}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(w))):
        raise RegistrationError("point pairs contain NaN or infinite coordinates")
    _check_spread(p, "scene")
    _check_spread(w, "world")

    mu_p, mu_w = p.mean(axis=0), w.mean(axis=0)
    P, W = p - mu_p, w - mu_w  # (N, 3)
    cov = W.T @ P / len(p)  # (3, 3) cross-covariance, world × scene
    U, D, Vt = np.linalg.svd(cov)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R = U @ S @ Vt
    var_p = np.mean(np.sum(P * P, axis=1))
    scale = float(np.trace(np.diag(D) @ S) / var_p)
    t = mu_w - scale * R @ mu_p
    T = Sim3(scale, vtf.SO3.from_matrix(R), t)
    residuals = np.linalg.norm(T.apply(p) - w, axis=1)
    return RegistrationResult(T, float(np.sqrt(np.mean(residuals**2))), residuals)
