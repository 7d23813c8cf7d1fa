"""Dead reckoning of a differential-drive base from wheel encoder ticks (and optionally IMU yaw).

The TurtleBot3 convention (turtlebot3_node `Odometry::calculate_odometry`):
    ds = r (Δφ_R + Δφ_L) / 2
    dθ = IMU yaw change, or r (Δφ_R − Δφ_L) / separation from the wheels alone
    x += ds cos(θ + dθ/2),  y += ds sin(θ + dθ/2),  θ += dθ      (midpoint integration)
"""

from __future__ import annotations

import dataclasses
import math

from rf.frames import se2_to_se3
from rf.links.base import Odometry

BURGER_WHEEL_RADIUS_M = 0.033
BURGER_WHEEL_SEPARATION_M = 0.160
XL430_TICKS_PER_REV = 4096


def wrap_angle(angle_rad: float) -> float:
    """Angle wrapped into (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def tick_delta(now: int, before: int) -> int:
    """Signed difference of two int32 encoder readings, correct across the int32 wrap."""
    return ((now - before + 2**31) % 2**32) - 2**31


@dataclasses.dataclass
class _Reference:
    stamp_s: float
    ticks_left: int
    ticks_right: int
    yaw_rad: float | None


class DiffDriveOdometry:
    """Integrates the pose of base_footprint in odom from successive encoder (and IMU) readings.

    `reset_reference()` forgets the last reading but keeps the pose, so a board that reappears
    with fresh counters (after a reconnect) does not make the robot jump.
    """

    def __init__(
        self,
        wheel_radius_m: float = BURGER_WHEEL_RADIUS_M,
        wheel_separation_m: float = BURGER_WHEEL_SEPARATION_M,
        ticks_per_rev: int = XL430_TICKS_PER_REV,
    ) -> None:
        if wheel_radius_m <= 0 or wheel_separation_m <= 0 or ticks_per_rev <= 0:
            raise ValueError("wheel radius, separation and ticks per revolution must be positive")
        self.wheel_radius_m = wheel_radius_m
        self.wheel_separation_m = wheel_separation_m
        self.rad_per_tick = 2.0 * math.pi / ticks_per_rev
        self.x_m = 0.0
        self.y_m = 0.0
        self.yaw_rad = 0.0
        self._ref: _Reference | None = None

    def reset_reference(self) -> None:
        self._ref = None

    def update(self, stamp_s: float, ticks_left: int, ticks_right: int, imu_yaw_rad: float | None = None) -> Odometry:
        """Advance with one reading; `imu_yaw_rad=None` integrates heading from the wheels."""
        ref = self._ref
        self._ref = _Reference(stamp_s, ticks_left, ticks_right, imu_yaw_rad)
        linear_mps = angular_rps = 0.0
        if ref is not None:
            dphi_left = tick_delta(ticks_left, ref.ticks_left) * self.rad_per_tick
            dphi_right = tick_delta(ticks_right, ref.ticks_right) * self.rad_per_tick
            ds = self.wheel_radius_m * (dphi_right + dphi_left) / 2.0
            if imu_yaw_rad is not None and ref.yaw_rad is not None:
                dtheta = wrap_angle(imu_yaw_rad - ref.yaw_rad)
            else:
                dtheta = self.wheel_radius_m * (dphi_right - dphi_left) / self.wheel_separation_m
            heading = self.yaw_rad + dtheta / 2.0
            self.x_m += ds * math.cos(heading)
            self.y_m += ds * math.sin(heading)
            self.yaw_rad = wrap_angle(self.yaw_rad + dtheta)
            dt = stamp_s - ref.stamp_s
            if dt > 0:
                linear_mps, angular_rps = ds / dt, dtheta / dt
        return Odometry(stamp_s, se2_to_se3(self.x_m, self.y_m, self.yaw_rad), linear_mps, angular_rps)
