"""Rigid and similarity transforms between the frames of REP-103/REP-105.

Frames used across the project (see DESIGN.md):
  world  — metres, x forward, y left, z up (viser's world).
  odom   — the robot's odometry frame, mapped into world by the configured start pose.
  base   — base_footprint, x forward, z up.
  camera — OpenCV optical frame: x right, y down, z forward.
  scene  — the frame a 3DGS file was trained in.

Rigid transforms are `viser.transforms.SE3` (quaternions wxyz); names follow `T_a_b`, the pose of
frame b expressed in frame a, so that `p_a = T_a_b @ p_b`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import numpy as np
import viser.transforms as vtf

# Rotation taking camera-optical axes (x right, y down, z forward) to body axes (x forward, y left,
# z up): the columns are the optical axes expressed in the body frame.
R_BODY_OPTICAL = np.array(
    [
        [0.0, 0.0, 1.0],
        [-1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
    ]
)


def se2_to_se3(x_m: float, y_m: float, yaw_rad: float) -> vtf.SE3:
    """Planar pose (x, y, yaw about +z) as an SE3."""
    return vtf.SE3.from_rotation_and_translation(
        vtf.SO3.from_z_radians(float(yaw_rad)), np.array([x_m, y_m, 0.0], dtype=np.float64)
    )


def yaw_of(T: vtf.SE3) -> float:
    """Heading about +z of a pose, radians in (-pi, pi]."""
    R = T.rotation().as_matrix()
    return math.atan2(R[1, 0], R[0, 0])


def camera_mount(
    forward_m: float, left_m: float, up_m: float, pitch_down_rad: float = 0.0
) -> vtf.SE3:
    """`T_base_camera` for a camera looking along the base's +x, optionally pitched down."""
    R = vtf.SO3.from_y_radians(pitch_down_rad).as_matrix() @ R_BODY_OPTICAL
    return vtf.SE3.from_rotation_and_translation(
        vtf.SO3.from_matrix(R), np.array([forward_m, left_m, up_m])
    )


@dataclasses.dataclass(frozen=True)
class Sim3:
    """Similarity `p_a = scale * R @ p_b + t` (e.g. `T_world_scene` of a registered 3DGS file)."""

    scale: float
    rotation: vtf.SO3
    translation: np.ndarray  # (3,) float64

    @staticmethod
    def identity() -> "Sim3":
        return Sim3(1.0, vtf.SO3.identity(), np.zeros(3))

    @staticmethod
    def from_config(cfg: Mapping[str, Any] | None) -> "Sim3":
        """From `{scale, rotation_wxyz, translation}`; missing keys mean identity."""
        if not cfg:
            return Sim3.identity()
        wxyz = np.asarray(cfg.get("rotation_wxyz", (1.0, 0.0, 0.0, 0.0)), dtype=np.float64)
        if wxyz.shape != (4,) or not np.all(np.isfinite(wxyz)) or np.linalg.norm(wxyz) < 1e-9:
            raise ValueError(f"rotation_wxyz must be 4 finite numbers, not {cfg.get('rotation_wxyz')!r}")
        scale = float(cfg.get("scale", 1.0))
        if not math.isfinite(scale) or scale <= 0:
            raise ValueError(f"scale must be a positive number, not {scale!r}")
        t = np.asarray(cfg.get("translation", (0.0, 0.0, 0.0)), dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"translation must be 3 finite numbers, not {cfg.get('translation')!r}")
        return Sim3(scale, vtf.SO3(wxyz / np.linalg.norm(wxyz)), t)

    def to_config(self) -> dict[str, Any]:
        return {
            "scale": float(self.scale),
            "rotation_wxyz": [float(v) for v in self.rotation.wxyz],
            "translation": [float(v) for v in self.translation],
        }

    def as_matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation.as_matrix()
        M[:3, 3] = self.translation
        return M

    def apply(self, points: np.ndarray | Sequence[float]) -> np.ndarray:
        """(..., 3) points in b → (..., 3) points in a."""
        p = np.asarray(points, dtype=np.float64)
        return self.scale * p @ self.rotation.as_matrix().T + self.translation

    def inverse(self) -> "Sim3":
        R_inv = self.rotation.inverse()
        return Sim3(1.0 / self.scale, R_inv, -(R_inv.as_matrix() @ self.translation) / self.scale)
