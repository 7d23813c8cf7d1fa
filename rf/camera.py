"""Pinhole camera intrinsics in the OpenCV convention (x right, y down, z forward)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of an undistorted pinhole camera; pixel centres at integer coordinates."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, not {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @staticmethod
    def from_K(K: np.ndarray, width: int, height: int) -> "PinholeCamera":
        """From a 3×3 intrinsic matrix."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got shape {K.shape}")
        return PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))

    @staticmethod
    def from_camera_info(info: Mapping[str, Any]) -> "PinholeCamera":
        """From a ROS `sensor_msgs/CameraInfo`-like dict (`k` on ROS 2, `K` on ROS 1, row-major)."""
        k = info.get("k", info.get("K"))
        if k is None or len(k) != 9:
            raise ValueError("CameraInfo needs a 9-element 'k' (ROS 2) or 'K' (ROS 1)")
        return PinholeCamera.from_K(np.asarray(k, dtype=np.float64).reshape(3, 3), int(info["width"]), int(info["height"]))

    @staticmethod
    def from_fov(vertical_fov_rad: float, width: int, height: int) -> "PinholeCamera":
        """Square pixels, principal point at the image centre, given the vertical field of view."""
        if not 0 < vertical_fov_rad < math.pi:
            raise ValueError(f"vertical field of view must be in (0, pi), got {vertical_fov_rad}")
        f = 0.5 * height / math.tan(0.5 * vertical_fov_rad)
        return PinholeCamera(f, f, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_rad(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view, radians."""
        return (2 * math.atan(0.5 * self.width / self.fx), 2 * math.atan(0.5 * self.height / self.fy))

    def scaled(self, width: int, height: int) -> "PinholeCamera":
        """The same camera at another resolution (e.g. a colour image registered to depth by scaling)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, int(width), int(height)
        )
