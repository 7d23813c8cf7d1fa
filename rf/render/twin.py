"""A TurtleBot3 Burger proxy as dense coloured surface samples in the `base` (base_footprint) frame.

Dimensions from the ROBOTIS URDF (turtlebot3_burger.urdf): 138 × 178 × 192 mm overall, body
box 0.140 m square centred 0.032 m behind the wheel axle, wheels r = 0.033 m, 0.018 m wide,
0.160 m apart, the LDS turret on top, plus the study's ZED Mini block at the camera mount
(0.08 m forward, 0.16 m up). Samples carry normals so the renderer can shade them.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

SPACING_M = 0.005  # sample pitch on every surface

PLATE_RGB = (0.22, 0.22, 0.24)
CORE_RGB = (0.30, 0.45, 0.32)  # the OpenCR / Raspberry Pi boards between the plates
WHEEL_RGB = (0.08, 0.08, 0.08)
LIDAR_RGB = (0.15, 0.15, 0.17)
LIDAR_TOP_RGB = (0.55, 0.55, 0.58)
CAMERA_RGB = (0.30, 0.30, 0.34)


@dataclasses.dataclass(frozen=True)
class TwinPoints:
    """points_base (N, 3) metres, normals_base (N, 3) unit, colors (N, 3) float32 in [0, 1]."""

    points_base: np.ndarray
    normals_base: np.ndarray
    colors: np.ndarray
    spacing_m: float = SPACING_M


def _grid(a: float, b: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Regular samples of the rectangle [-a/2, a/2] × [-b/2, b/2], flattened."""
    u = np.linspace(-a / 2, a / 2, max(2, int(round(a / spacing)) + 1))
    v = np.linspace(-b / 2, b / 2, max(2, int(round(b / spacing)) + 1))
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return uu.ravel(), vv.ravel()


def _box(center: tuple[float, float, float], size: tuple[float, float, float], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples and outward normals of the six faces of an axis-aligned box."""
    c, s = np.asarray(center), np.asarray(size)
    pts, nrm = [], []
    for axis in range(3):
        i, j = [a for a in range(3) if a != axis]
        u, v = _grid(s[i], s[j], spacing)
        for sign in (-1.0, 1.0):
            p = np.zeros((u.size, 3))
            p[:, i], p[:, j], p[:, axis] = u, v, sign * s[axis] / 2
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p + c)
            nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def _cylinder(center: tuple[float, float, float], radius: float, length: float, axis: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples and normals of a closed cylinder along coordinate `axis` (0 = x, 1 = y, 2 = z)."""
    n_around = max(8, int(np.ceil(2 * np.pi * radius / spacing)))
    theta = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    h = np.linspace(-length / 2, length / 2, max(2, int(round(length / spacing)) + 1))
    tt, hh = np.meshgrid(theta, h, indexing="ij")
    side = np.stack([radius * np.cos(tt.ravel()), radius * np.sin(tt.ravel()), hh.ravel()], axis=1)
    side_n = np.stack([np.cos(tt.ravel()), np.sin(tt.ravel()), np.zeros(tt.size)], axis=1)
    rings = np.linspace(0, radius, max(2, int(round(radius / spacing)) + 1))
    caps, caps_n = [], []
    for sign in (-1.0, 1.0):
        for rr in rings:
            k = max(1, int(np.ceil(2 * np.pi * rr / spacing)))
            a = np.linspace(0, 2 * np.pi, k, endpoint=False)
            caps.append(np.stack([rr * np.cos(a), rr * np.sin(a), np.full(k, sign * length / 2)], axis=1))
            caps_n.append(np.tile([0.0, 0.0, sign], (k, 1)))
    p = np.concatenate([side, *caps])
    n = np.concatenate([side_n, *caps_n])
    # The local cylinder runs along z; permute coordinates so it runs along `axis`.
    perm = {0: [2, 0, 1], 1: [1, 2, 0], 2: [0, 1, 2]}[axis]
    return p[:, perm] + np.asarray(center), n[:, perm]


@functools.cache
def burger_points(spacing_m: float = SPACING_M) -> TwinPoints:
    """The Burger proxy (cached: it is the same for every frame)."""
    body_x = -0.032
    parts: list[tuple[tuple[np.ndarray, np.ndarray], tuple[float, float, float]]] = []
    for z in (0.012, 0.058, 0.104, 0.150):
        parts.append((_box((body_x, 0.0, z), (0.138, 0.138, 0.004), spacing_m), PLATE_RGB))
    parts.append((_box((body_x, 0.0, 0.081), (0.110, 0.100, 0.130), spacing_m), CORE_RGB))
    for side in (-1.0, 1.0):
        parts.append((_cylinder((0.0, side * 0.080, 0.033), 0.033, 0.018, 1, spacing_m), WHEEL_RGB))
    parts.append((_cylinder((body_x, 0.0, 0.170), 0.035, 0.036, 2, spacing_m), LIDAR_RGB))
    parts.append((_cylinder((body_x, 0.0, 0.190), 0.030, 0.004, 2, spacing_m), LIDAR_TOP_RGB))
    parts.append((_box((0.08, 0.0, 0.16), (0.027, 0.125, 0.031), spacing_m), CAMERA_RGB))
    points = np.concatenate([p for (p, _), _ in parts])
    normals = np.concatenate([n for (_, n), _ in parts])
    colors = np.concatenate([np.tile(np.asarray(c, np.float32), (len(p), 1)) for (p, _), c in parts])
    return TwinPoints(points.astype(np.float32), normals.astype(np.float32), colors, spacing_m)
