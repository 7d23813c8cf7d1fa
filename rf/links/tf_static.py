"""The robot's static transform tree (`/tf_static`, tf2_msgs/TFMessage) and camera mounts from it.

A robot that publishes its URDF (robot_state_publisher) and a ZED wrapper publishes, latched on
`/tf_static`, e.g. `base_footprint → base_link → zed_camera_link → zed_camera_center →
zed_left_camera_frame → zed_left_camera_frame_optical`. `T_base_camera` for a depth image is the
chain from the base frame to the frame its `header.frame_id` names: the exact mount, the left
sensor's 3 cm offset from the camera's centre line included, with no YAML to keep in step.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

import numpy as np
import viser.transforms as vtf

from rf.frames import R_BODY_OPTICAL

# REP-103 optical frames: `*_optical_frame` (ROS convention, ZED wrapper up to 4.x) and
# `*_frame_optical` (ZED ROS 2 wrapper 5.x).
OPTICAL_SUFFIXES = ("_optical_frame", "_frame_optical")
_MAX_DEPTH = 64  # longer parent chains than this are a loop in a broken tree


def is_optical_frame(frame_id: str) -> bool:
    """Whether `frame_id` names a camera optical frame (x right, y down, z forward)."""
    return frame_id.rstrip("/").endswith(OPTICAL_SUFFIXES)


def _frame(name: Any) -> str:
    return str(name).strip().lstrip("/")  # ROS 1 allowed a leading slash; tf2 does not


def _se3(transform: Mapping[str, Any]) -> vtf.SE3:
    t, q = transform["translation"], transform["rotation"]
    wxyz = np.array([q["w"], q["x"], q["y"], q["z"]], dtype=np.float64)
    norm = float(np.linalg.norm(wxyz))
    if not np.isfinite(norm) or norm < 1e-6:
        raise ValueError(f"transform rotation {q!r} is not a quaternion")
    xyz = np.array([t["x"], t["y"], t["z"]], dtype=np.float64)
    if not np.all(np.isfinite(xyz)):
        raise ValueError(f"transform translation {t!r} is not finite")
    return vtf.SE3.from_rotation_and_translation(vtf.SO3(wxyz / norm), xyz)


class StaticTransforms:
    """Static transforms by child frame (thread-safe): `add` TFMessages, `mount` camera frames."""

    def __init__(self, base_frame: str = "base_footprint") -> None:
        self.base_frame = _frame(base_frame)
        self._lock = threading.Lock()
        self._parent: dict[str, tuple[str, vtf.SE3]] = {}  # child → (parent, T_parent_child)

    def add(self, msg: Mapping[str, Any]) -> int:
        """Take a tf2_msgs/TFMessage; returns how many transforms it held. ValueError if malformed."""
        entries = msg.get("transforms")
        if not isinstance(entries, list):
            raise ValueError("TFMessage has no 'transforms' list")
        parsed = [(_frame(e["child_frame_id"]), _frame(e["header"]["frame_id"]), _se3(e["transform"])) for e in entries]
        with self._lock:
            for child, parent, T in parsed:
                self._parent[child] = (parent, T)
        return len(parsed)

    def lookup(self, frame_id: str) -> vtf.SE3 | None:
        """`T_base_frame`, or None while the tree does not (yet) connect `frame_id` to the base."""
        frame = _frame(frame_id)
        T = vtf.SE3.identity()
        with self._lock:
            for _ in range(_MAX_DEPTH):
                if frame == self.base_frame:
                    return T
                link = self._parent.get(frame)
                if link is None:
                    return None
                frame, T_parent_child = link
                T = T_parent_child @ T
        return None

    def mount(self, frame_id: str, optical: bool | None = None) -> vtf.SE3 | None:
        """`T_base_camera` (optical axes) for data stamped with `frame_id`, or None if unknown.

        Data in an optical frame (`optical`; None: judged by the frame's name) is placed by that
        frame itself; data in a body-axes frame (x forward, y left, z up: a PointCloud2 from some
        drivers) is turned into optical axes by the link, so its mount is that frame followed by the
        body→optical rotation.
        """
        T_base_frame = self.lookup(frame_id)
        if optical is None:
            optical = is_optical_frame(frame_id)
        if T_base_frame is None or optical:
            return T_base_frame
        return T_base_frame @ vtf.SE3.from_rotation_and_translation(vtf.SO3.from_matrix(R_BODY_OPTICAL), np.zeros(3))
