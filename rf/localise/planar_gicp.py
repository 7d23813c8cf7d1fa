"""GICP restricted to the ground plane: the 3 DoF (x, y, yaw) of a ground robot's map → odom.

small_gicp's own `align` optimises all 6 DoF, and its Python API cannot restrict them (the C++
library's DoF-restricting factor is not bound). Facing a wall with little floor in view, pitch and
the translation towards the wall trade off against each other, and 6-DoF GICP settles centimetres
off towards the wall with a few degrees of pitch that projecting onto the plane then throws away.
So the optimisation here is small_gicp's GICP cost (the same voxel-thinned points, the same
per-point covariances and KD-tree correspondences, the Mahalanobis distance through
`(C_target + R C_source Rᵀ)⁻¹`) over (x, y, yaw) only, by Gauss–Newton, with yaw taken about the
robot (`pivot_xy`) so the information matrix reads in metres at the robot.

Each step is solved only along the directions whose information (an eigenvalue of the 3 × 3
Hessian; yaw scaled by a 1 m lever) reaches `min_information`: along a blank wall or down a
corridor the estimate does not move at all, rather than wandering on noise (degeneracy-aware
solution remapping, Zhang et al., ICRA 2016).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import viser.transforms as vtf

from rf.frames import yaw_of
from rf.localise.planar import RobotDelta, apply_at
from rf.localise.target import RegistrationTarget


@dataclasses.dataclass(frozen=True)
class PlanarFit:
    """T_world_odom: the fitted correction (planar). information: the (3,) eigenvalues, ascending, of
    the (3, 3) information matrix over (x m, y m, yaw rad at the pivot, as m at 1 m) in world axes at
    the last step. held: directions not solved for, (K, 3)."""

    T_world_odom: vtf.SE3
    information: np.ndarray
    held: np.ndarray
    converged: bool
    iterations: int
    pairs: int  # correspondences at the last step


def align_planar(
    target: RegistrationTarget,
    source_odom: np.ndarray,
    source_covs: np.ndarray,
    T_init: vtf.SE3,
    pivot_xy: np.ndarray,
    max_correspondence_m: float,
    max_iterations: int,
    min_information: float,
    threads: int = 1,
) -> PlanarFit:
    """Fit `T_world_odom` so the source points (N, 3 odom) lie on the target; `source_covs` (N, 3, 3)."""
    T = T_init
    values, held = np.zeros(3), np.zeros((0, 3))
    converged, pairs, iterations = False, 0, 0
    for iterations in range(1, max_iterations + 1):
        yaw = yaw_of(T)
        R = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        t = T.translation()
        q = source_odom @ R.T + t  # (N, 3) world
        index, sq = target.tree.batch_nearest_neighbor_search(q, num_threads=threads)
        index, sq = np.asarray(index), np.asarray(sq)
        ok = (index >= 0) & (sq <= max_correspondence_m**2)
        pairs = int(np.count_nonzero(ok))
        if pairs < 6:
            break
        q_ok = q[ok]
        C = target.covs[index[ok]] + R @ source_covs[ok] @ R.T  # (M, 3, 3)
        W = np.linalg.inv(C)
        r = target.points_world[index[ok]] - q_ok  # (M, 3) residuals
        d = q_ok[:, :2] - pivot_xy  # (M, 2) from the pivot
        J = np.zeros((pairs, 3, 3))  # d q / d (x, y, yaw about the pivot)
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 0, 2] = -d[:, 1]
        J[:, 1, 2] = d[:, 0]
        JtW = np.einsum("mji,mjk->mik", J, W)  # (M, 3, 3)
        H = np.einsum("mij,mjk->ik", JtW, J)
        g = np.einsum("mij,mj->i", JtW, r)
        values, vectors = np.linalg.eigh(H)
        strong = values >= min_information
        held = vectors[:, ~strong].T
        step = vectors[:, strong] @ ((vectors[:, strong].T @ g) / values[strong])  # (3,)
        T = apply_at(RobotDelta(step[:2], float(step[2])), T, pivot_xy)
        if np.hypot(step[0], step[1]) < 1e-4 and abs(step[2]) < 1e-4:
            converged = True
            break
    return PlanarFit(T, values, held, converged, iterations, pairs)
