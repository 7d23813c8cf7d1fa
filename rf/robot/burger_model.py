"""The TurtleBot3 Burger's geometry, once, in the `base` (base_footprint) frame: x forward, z up.

Every twin (the viser meshes, the headless renderer's surface samples, the WebXR page's meshes)
is derived from `burger_parts`, so they all show the same robot. Dimensions follow the ROBOTIS
URDF (turtlebot3_burger.urdf) and data sheet: 138 × 178 × 192 mm overall; four 138 mm square
waffle plates with the body centred 32 mm behind the wheel axle; wheels r = 33 mm, 18 mm wide,
160 mm apart on the axle at base_footprint's origin (0.160 + 0.018 = the 178 mm width); the LDS
turret on top (its cap at 192 mm); plus the study's camera block at the configured mount.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

BODY_CENTER_X_M = -0.032  # the plates' centre, behind the wheel axle
PLATE_SIZE_M = (0.138, 0.138, 0.004)
PLATE_HEIGHTS_M = (0.012, 0.058, 0.104, 0.150)  # plate centres above base_footprint
WHEEL_RADIUS_M = 0.033
WHEEL_WIDTH_M = 0.018
WHEEL_SEPARATION_M = 0.160
LIDAR_RADIUS_M = 0.035
DEFAULT_CAMERA_XYZ_M = (0.08, 0.0, 0.16)  # CameraMountConfig's default (the paper's ZED Mini)


@dataclasses.dataclass(frozen=True)
class Box:
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """A closed cylinder along the base frame's `axis`."""

    center_m: tuple[float, float, float]
    radius_m: float
    length_m: float
    axis: Literal["x", "y", "z"]


Solid = Box | Cylinder


@dataclasses.dataclass(frozen=True)
class Part:
    """Solids of one material: `rgb` 0..255."""

    name: str
    rgb: tuple[int, int, int]
    solids: tuple[Solid, ...]


def burger_parts(camera_xyz_m: tuple[float, float, float] = DEFAULT_CAMERA_XYZ_M) -> tuple[Part, ...]:
    """The Burger as convex solids grouped by material, with the camera block at `camera_xyz_m`."""
    cx = BODY_CENTER_X_M
    top = PLATE_HEIGHTS_M[-1]
    plates = tuple(Box((cx, 0.0, z), PLATE_SIZE_M) for z in PLATE_HEIGHTS_M)
    standoffs = tuple(
        Cylinder((cx + sx * 0.055, sy * 0.055, 0.5 * (PLATE_HEIGHTS_M[0] + top)), 0.004, top - PLATE_HEIGHTS_M[0], "z")
        for sx in (-1, 1) for sy in (-1, 1)
    )  # fmt: skip
    wheels = tuple(
        Cylinder((0.0, side * WHEEL_SEPARATION_M / 2.0, WHEEL_RADIUS_M), WHEEL_RADIUS_M, WHEEL_WIDTH_M, "y")
        for side in (-1, 1)
    )
    caster = (Cylinder((cx - 0.05, 0.0, 0.01), 0.01, 0.012, "y"),)
    boards = (
        Box((cx, 0.0, PLATE_HEIGHTS_M[1] + 0.012), (0.10, 0.10, 0.02)),  # OpenCR
        Box((cx, 0.0, PLATE_HEIGHTS_M[2] + 0.012), (0.085, 0.056, 0.02)),  # Raspberry Pi
    )
    battery = (Box((cx, 0.0, PLATE_HEIGHTS_M[0] + 0.015), (0.09, 0.07, 0.026)),)
    lidar = (
        Cylinder((cx, 0.0, top + 0.010), 0.04, 0.016, "z"),  # the LDS base
        Cylinder((cx, 0.0, top + 0.030), LIDAR_RADIUS_M, 0.024, "z"),  # the turret, top at 0.192 m
    )
    camera = (
        Box(camera_xyz_m, (0.027, 0.124, 0.030)),
        Box((camera_xyz_m[0] - 0.03, 0.0, camera_xyz_m[2] - 0.008), (0.06, 0.02, 0.006)),  # bracket
    )
    return (
        Part("plates", (52, 54, 60), plates + standoffs),
        Part("wheels", (24, 24, 26), wheels + caster),
        Part("boards", (34, 120, 74), boards),
        Part("battery", (200, 160, 40), battery),
        Part("lidar", (70, 72, 80), lidar),
        Part("camera", (40, 110, 220), camera),
    )
