"""Render cameras: intrinsics plus `T_world_camera`, in the OpenCV optical convention.

The camera frame has x right, y down, z forward (the same as `rf.camera.PinholeCamera` and the
robot's depth camera), so a point `p_world` lands at pixel `K @ (T_camera_world @ p_world)`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import numpy as np
import pydantic
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.frames import Sim3, yaw_of
from rf.render.errors import RenderError

WORLD_UP = np.array([0.0, 0.0, 1.0])


class FollowCameraConfig(pydantic.BaseModel):
    """Where the egocentric follow camera rides relative to the robot base (shared with viser).

    The eye sits `back_m` behind and `up_m` above `base_footprint` along the robot's heading and
    looks at a point `look_ahead_m` in front of the base at height `look_at_height_m`, so the
    view pitches down toward the floor ahead. Only the heading (yaw) of the base is used, so the
    horizon stays level when odometry reports roll or pitch. The defaults put the eye "right
    behind" the twin as in the paper's egocentric mode: at the study maze's start poses, 0.35 m
    from the room wall, a camera much further back would sit inside the wall.
    """

    model_config = pydantic.ConfigDict(extra="forbid")

    back_m: float = pydantic.Field(0.3, ge=0.0, le=20.0)
    up_m: float = pydantic.Field(0.35, ge=0.0, le=20.0)
    look_ahead_m: float = pydantic.Field(1.0, gt=0.0, le=50.0)
    look_at_height_m: float = pydantic.Field(0.1, ge=-5.0, le=20.0)
    vertical_fov_deg: float = pydantic.Field(60.0, gt=1.0, lt=179.0)

    def eye_and_target(self, T_world_base: vtf.SE3) -> tuple[np.ndarray, np.ndarray]:
        """(eye, target), each (3,) float64 world metres, for a base pose."""
        yaw = yaw_of(T_world_base)
        heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        base = np.asarray(T_world_base.translation(), dtype=np.float64)
        eye = base - self.back_m * heading + np.array([0.0, 0.0, self.up_m])
        target = base + self.look_ahead_m * heading
        target[2] = base[2] + self.look_at_height_m
        return eye, target


def _finite_vector(name: str, value: Sequence[float] | np.ndarray, size: int) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        raise RenderError(f"{name} must be {size} finite numbers, got {value!r}")
    return v


def look_at_rotation(eye: np.ndarray, target: np.ndarray, up: np.ndarray = WORLD_UP) -> np.ndarray:
    """(3, 3) `R_world_camera` of an optical camera at `eye` looking at `target`.

    Columns are the camera's x (right), y (down), z (forward) axes in world coordinates. Looking
    straight along `up` (e.g. a top-down view) has no defined roll; world +y is then taken as
    the image's up direction.
    """
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise RenderError(f"look-at eye and target coincide at {eye.tolist()}")
    forward = forward / norm
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


@dataclasses.dataclass(frozen=True)
class RenderCamera:
    """A posed pinhole camera: `intrinsics` and the camera's pose `T_world_camera`."""

    intrinsics: PinholeCamera
    T_world_camera: vtf.SE3

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def height(self) -> int:
        return self.intrinsics.height

    @property
    def position_world(self) -> np.ndarray:
        """(3,) float64 camera centre, world metres."""
        return np.asarray(self.T_world_camera.translation(), dtype=np.float64)

    @property
    def T_camera_world(self) -> vtf.SE3:
        return self.T_world_camera.inverse()

    @staticmethod
    def intrinsics_from_fov(width: int, height: int, vertical_fov_deg: float) -> PinholeCamera:
        """Square pixels, centred principal point; `RenderError` for a bad size or angle."""
        if not (isinstance(width, int) and isinstance(height, int)) or width <= 0 or height <= 0:
            raise RenderError(f"image size must be positive integers, got {width!r}x{height!r}")
        if not (math.isfinite(vertical_fov_deg) and 0.0 < vertical_fov_deg < 180.0):
            raise RenderError(f"vertical field of view must be in (0, 180) degrees, got {vertical_fov_deg!r}")
        return PinholeCamera.from_fov(math.radians(vertical_fov_deg), width, height)

    @staticmethod
    def from_pose(T_world_camera: vtf.SE3, intrinsics: PinholeCamera) -> "RenderCamera":
        """From a pose; `RenderError` for a non-finite pose or a zero quaternion."""
        wxyz = np.asarray(T_world_camera.rotation().wxyz, dtype=np.float64)
        t = np.asarray(T_world_camera.translation(), dtype=np.float64)
        if not (np.all(np.isfinite(wxyz)) and np.all(np.isfinite(t))):
            raise RenderError(f"camera pose must be finite, got wxyz={wxyz.tolist()} xyz={t.tolist()}")
        norm = np.linalg.norm(wxyz)
        if norm < 1e-9:
            raise RenderError("camera quaternion is zero")
        pose = vtf.SE3.from_rotation_and_translation(vtf.SO3(wxyz / norm), t)
        return RenderCamera(intrinsics, pose)

    @staticmethod
    def from_xyz_wxyz(xyz: Sequence[float], wxyz: Sequence[float], intrinsics: PinholeCamera) -> "RenderCamera":
        """From a position (world metres) and a camera-to-world quaternion (any non-zero norm)."""
        t = _finite_vector("camera position", xyz, 3)
        q = _finite_vector("camera quaternion (w, x, y, z)", wxyz, 4)
        # from_pose refuses a zero quaternion and normalises any other.
        return RenderCamera.from_pose(vtf.SE3.from_rotation_and_translation(vtf.SO3(q), t), intrinsics)

    @staticmethod
    def look_at(
        eye: Sequence[float],
        target: Sequence[float],
        intrinsics: PinholeCamera,
        up: Sequence[float] = (0.0, 0.0, 1.0),
    ) -> "RenderCamera":
        """A camera at `eye` (world metres) looking at `target`, rolled so `up` is up in the image."""
        e = _finite_vector("look-at eye", eye, 3)
        t = _finite_vector("look-at target", target, 3)
        u = _finite_vector("look-at up", up, 3)
        if np.linalg.norm(u) < 1e-9:
            raise RenderError("look-at up vector is zero")
        R = look_at_rotation(e, t, u / np.linalg.norm(u))
        return RenderCamera(intrinsics, vtf.SE3.from_rotation_and_translation(vtf.SO3.from_matrix(R), e))

    @staticmethod
    def follow(T_world_base: vtf.SE3, intrinsics: PinholeCamera, config: FollowCameraConfig) -> "RenderCamera":
        """The egocentric follow view of a robot at `T_world_base` (see `FollowCameraConfig`)."""
        eye, target = config.eye_and_target(T_world_base)
        return RenderCamera.look_at(eye, target, intrinsics)

    @staticmethod
    def from_inria(entry: Mapping[str, Any], T_world_scene: Sim3 | None = None) -> "RenderCamera":
        """From one entry of an INRIA 3DGS `cameras.json`.

        Fields: id, img_name, width, height, position (camera centre, scene frame), rotation
        (3×3 camera-to-world, rows, COLMAP/OpenCV axes), fx, fy. The pose is carried into the
        world by `T_world_scene` (a similarity moves the centre and turns the axes; intrinsics
        are unchanged).
        """
        try:
            width, height = int(entry["width"]), int(entry["height"])
            fx, fy = float(entry["fx"]), float(entry["fy"])
            position = _finite_vector("cameras.json position", entry["position"], 3)
            R = np.asarray(entry["rotation"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise RenderError(f"cameras.json entry {entry.get('id', '?')!r} is malformed: {exc}") from exc
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise RenderError(f"cameras.json rotation must be a finite 3x3 matrix, got shape {R.shape}")
        if abs(np.linalg.det(R) - 1.0) > 1e-3 or not np.allclose(R.T @ R, np.eye(3), atol=1e-3):
            raise RenderError("cameras.json rotation is not a rotation matrix")
        try:
            intrinsics = PinholeCamera(fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, width, height)
        except ValueError as exc:
            raise RenderError(f"cameras.json intrinsics: {exc}") from exc
        if T_world_scene is not None:
            position = T_world_scene.apply(position)
            R = T_world_scene.rotation.as_matrix() @ R
        pose = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_matrix(R), position)
        return RenderCamera(intrinsics, pose)
