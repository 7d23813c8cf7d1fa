"""Planar corrections of `T_world_odom`, taken about the robot rather than the odom origin.

A ground robot's map → odom correction is an SE(2) motion of the world. Expressed about the
origin of odom, a small yaw change would swing a robot two metres away by centimetres; expressed
about the robot's own position `p` it reads as what the operator sees: the twin turning by `dyaw`
on the spot and shifting by `d`. Every limit (gating, rate, jump) applies to that pair.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import viser.transforms as vtf

from rf.frames import se2_to_se3, yaw_of
from rf.links.diff_drive_odometry import wrap_angle


def planar(T: vtf.SE3) -> vtf.SE3:
    """The SE(2) part of a pose: its x, y and yaw (z, roll and pitch dropped)."""
    x, y = T.translation()[:2]
    return se2_to_se3(float(x), float(y), yaw_of(T))


@dataclasses.dataclass(frozen=True)
class RobotDelta:
    """A world motion seen at the robot: shift `d_m` (2,) of the robot's position, turn `dyaw_rad`."""

    d_m: np.ndarray
    dyaw_rad: float

    @property
    def distance_m(self) -> float:
        return float(np.hypot(*self.d_m))


def delta_at(T_new: vtf.SE3, T_old: vtf.SE3, p_world_xy: np.ndarray) -> RobotDelta:
    """The world motion `T_new · T_old⁻¹` seen at the point `p_world_xy` (2,)."""
    D = T_new @ T_old.inverse()
    p = np.array([p_world_xy[0], p_world_xy[1], 0.0])
    moved = D.apply(p)
    return RobotDelta(moved[:2] - p[:2], wrap_angle(yaw_of(D)))


def apply_at(delta: RobotDelta, T_old: vtf.SE3, p_world_xy: np.ndarray) -> vtf.SE3:
    """`T_old` moved by `delta` (turn about `p_world_xy`, then shift): the inverse of `delta_at`."""
    c, s = math.cos(delta.dyaw_rad), math.sin(delta.dyaw_rad)
    px, py = float(p_world_xy[0]), float(p_world_xy[1])
    # x' = R (x - p) + p + d
    tx = px + delta.d_m[0] - (c * px - s * py)
    ty = py + delta.d_m[1] - (s * px + c * py)
    return se2_to_se3(tx, ty, delta.dyaw_rad) @ T_old


def limit(delta: RobotDelta, fraction: float, max_shift_m: float, max_turn_rad: float) -> RobotDelta:
    """`fraction` of `delta`, its shift no longer than `max_shift_m` and its turn no larger than `max_turn_rad`."""
    d = delta.d_m * fraction
    n = float(np.hypot(*d))
    if n > max_shift_m:
        d = d * (max_shift_m / n)
    turn = max(-max_turn_rad, min(max_turn_rad, delta.dyaw_rad * fraction))
    return RobotDelta(d, turn)
