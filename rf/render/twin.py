"""The TurtleBot3 Burger (`rf.robot.burger_model`) as dense coloured surface samples in the `base`
(base_footprint) frame, for the headless renderer. Samples carry normals so the renderer can shade
them.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from rf.robot.burger_model import DEFAULT_CAMERA_XYZ_M, Box, burger_parts

SPACING_M = 0.005  # sample pitch on every surface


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
def burger_points(spacing_m: float = SPACING_M,
                  camera_xyz_m: tuple[float, float, float] = DEFAULT_CAMERA_XYZ_M) -> TwinPoints:
    """The Burger's surfaces, its camera at `camera_xyz_m`, sampled every `spacing_m` (cached: it is
    the same for every frame)."""
    points, normals, colors = [], [], []
    for part in burger_parts(camera_xyz_m):
        for solid in part.solids:
            if isinstance(solid, Box):
                p, n = _box(solid.center_m, solid.size_m, spacing_m)
            else:
                p, n = _cylinder(solid.center_m, solid.radius_m, solid.length_m, "xyz".index(solid.axis), spacing_m)
            points.append(p)
            normals.append(n)
            colors.append(np.tile(np.asarray(part.rgb, np.float32) / 255.0, (len(p), 1)))
    return TwinPoints(np.concatenate(points).astype(np.float32), np.concatenate(normals).astype(np.float32),
                      np.concatenate(colors).astype(np.float32), spacing_m)
