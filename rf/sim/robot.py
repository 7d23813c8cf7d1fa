"""A differential-drive TurtleBot3 Burger on the maze floor: limits, acceleration, wall contact.

The base is a disc of `radius_m` in the world's xy plane. Each step integrates the unicycle arc
exactly; if the disc would overlap a box at the end of the step, the step is cut at the last
contact-free fraction of the arc (bisection along the arc, so contact is found to well under a
micrometre and the disc can never tunnel: one step moves at most max speed × dt, millimetres,
far less than any wall's thickness). The translation then stops (speed zeroed: the robot rests
against the wall) and the rest of the step's rotation is applied on the spot, which a disc can
always do. Backing away, or turning away and driving, is free again. Other robots in the same
maze (`rf.sim.bodies`) are discs it keeps clear of in the same way.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import pydantic

from rf.links.diff_drive_odometry import wrap_angle
from rf.sim.geometry import MazeGeometry

_BISECTION_STEPS = 20  # 2 mm steps resolved to 2 nm


class BurgerParams(pydantic.BaseModel):
    """Physical limits of the simulated base (TurtleBot3 Burger)."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)

    radius_m: float = pydantic.Field(0.105, gt=0, description="collision disc (the Burger is 138 x 178 mm)")
    max_linear_mps: float = pydantic.Field(0.21, gt=0, description="the OpenCR board clamps to about 0.21 m/s")
    max_angular_rps: float = pydantic.Field(2.63, gt=0, description="the OpenCR board clamps to about 2.63 rad/s")
    max_linear_accel_mps2: float = pydantic.Field(0.5, gt=0)
    max_angular_accel_rps2: float = pydantic.Field(4.0, gt=0)


@dataclasses.dataclass(frozen=True)
class Segment:
    """One piece of motion in the base frame: an arc of length `ds_m` turning by `dyaw_rad`."""

    ds_m: float
    dyaw_rad: float


def advance(x_m: float, y_m: float, yaw_rad: float, seg: Segment) -> tuple[float, float, float]:
    """Pose after driving the arc `seg` (exact for constant speeds), yaw wrapped to (-pi, pi]."""
    if abs(seg.dyaw_rad) < 1e-12:
        x = x_m + seg.ds_m * math.cos(yaw_rad)
        y = y_m + seg.ds_m * math.sin(yaw_rad)
    else:
        radius = seg.ds_m / seg.dyaw_rad
        x = x_m + radius * (math.sin(yaw_rad + seg.dyaw_rad) - math.sin(yaw_rad))
        y = y_m - radius * (math.cos(yaw_rad + seg.dyaw_rad) - math.cos(yaw_rad))
    return x, y, wrap_angle(yaw_rad + seg.dyaw_rad)


def clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


@dataclasses.dataclass
class StepResult:
    segments: list[Segment]  # the motion actually made this step, in order
    contact_began: bool  # the step ended against a wall it was not touching before
    blocked: bool  # translation was cut short this step


class DiffDriveRobot:
    """State and dynamics of the base; not thread-safe (the world serialises access)."""

    def __init__(self, geometry: MazeGeometry, params: BurgerParams, x_m: float, y_m: float, yaw_rad: float,
                 others_clearance: Callable[[float, float, float], float] | None = None) -> None:
        """`others_clearance(x, y, radius)`: the gap to the nearest other robot (several in one maze)."""
        clearance = geometry.circle_clearance(x_m, y_m, params.radius_m)
        if clearance < 0:
            raise ValueError(f"start pose ({x_m}, {y_m}) puts the robot {-clearance:.3f} m into the geometry")
        self.geometry = geometry
        self.others_clearance = others_clearance
        self.params = params
        self.x_m, self.y_m, self.yaw_rad = float(x_m), float(y_m), wrap_angle(float(yaw_rad))
        self.linear_mps = 0.0  # actual body speeds
        self.angular_rps = 0.0
        self.target_linear_mps = 0.0  # last command, already clamped to the board's limits
        self.target_angular_rps = 0.0
        self.in_contact = False

    def command(self, linear_mps: float, angular_rps: float) -> tuple[float, float]:
        """Set the target twist, clamped like the OpenCR board does; returns what was kept."""
        if not (math.isfinite(linear_mps) and math.isfinite(angular_rps)):
            raise ValueError(f"velocity must be finite, got ({linear_mps}, {angular_rps})")
        self.target_linear_mps = clamp(linear_mps, self.params.max_linear_mps)
        self.target_angular_rps = clamp(angular_rps, self.params.max_angular_rps)
        return self.target_linear_mps, self.target_angular_rps

    def clearance_m(self, x_m: float | None = None, y_m: float | None = None) -> float:
        x_m, y_m = self.x_m if x_m is None else x_m, self.y_m if y_m is None else y_m
        walls = self.geometry.circle_clearance(x_m, y_m, self.params.radius_m)
        if self.others_clearance is None:
            return walls
        return min(walls, self.others_clearance(x_m, y_m, self.params.radius_m))

    def step(self, dt_s: float) -> StepResult:
        p = self.params
        # Ramp towards the target within the acceleration limits, then move at the mean speed.
        v0, w0 = self.linear_mps, self.angular_rps
        v1 = v0 + clamp(self.target_linear_mps - v0, p.max_linear_accel_mps2 * dt_s)
        w1 = w0 + clamp(self.target_angular_rps - w0, p.max_angular_accel_rps2 * dt_s)
        full = Segment(0.5 * (v0 + v1) * dt_s, 0.5 * (w0 + w1) * dt_s)
        self.linear_mps, self.angular_rps = v1, w1
        end = advance(self.x_m, self.y_m, self.yaw_rad, full)
        if full.ds_m == 0.0 or self.clearance_m(end[0], end[1]) >= 0.0:
            self.x_m, self.y_m, self.yaw_rad = end
            was = self.in_contact
            self.in_contact = full.ds_m == 0.0 and was
            return StepResult([full], contact_began=False, blocked=False)
        # Largest fraction of the arc that stays clear: clear at `lo`, overlapping at `hi`.
        lo, hi = 0.0, 1.0
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            x, y, _ = advance(self.x_m, self.y_m, self.yaw_rad, Segment(full.ds_m * mid, full.dyaw_rad * mid))
            if self.clearance_m(x, y) >= 0.0:
                lo = mid
            else:
                hi = mid
        moved = Segment(full.ds_m * lo, full.dyaw_rad * lo)
        turn = Segment(0.0, full.dyaw_rad * (1.0 - lo))
        pose = advance(self.x_m, self.y_m, self.yaw_rad, moved)
        self.x_m, self.y_m, self.yaw_rad = advance(*pose, turn)
        self.linear_mps = 0.0
        began = not self.in_contact
        self.in_contact = True
        return StepResult([moved, turn], contact_began=began, blocked=True)
