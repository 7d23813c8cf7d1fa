"""The TurtleBot3 Burger digital twin as a few coloured triangle meshes in the base frame.

Dimensions follow the Burger (138 × 178 × 192 mm; wheels r = 33 mm, 160 mm apart on the axle at
base_footprint's origin; four waffle plates; the LDS lidar on top; the body centred 32 mm behind
the axle) plus the camera block at the configured mount. `burger_meshes(cut_x_m=...)` returns the
same model clipped to the half-space x ≤ cut: clamping x of every vertex of a convex part onto the
cut plane gives exactly that part's intersection with the half-space, its flat face on the plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np

BODY_CENTER_X_M = -0.032
PLATE_SIZE_M = (0.138, 0.150, 0.004)
PLATE_HEIGHTS_M = (0.035, 0.075, 0.115, 0.150)
WHEEL_RADIUS_M = 0.033
WHEEL_WIDTH_M = 0.018
WHEEL_SEPARATION_M = 0.160
LIDAR_RADIUS_M = 0.035
LIDAR_HEIGHT_M = 0.03


@dataclasses.dataclass(frozen=True)
class TwinMesh:
    name: str
    vertices: np.ndarray  # (V, 3) float32 base frame, metres
    faces: np.ndarray  # (F, 3) uint32
    color: tuple[int, int, int]


def box(center: tuple[float, float, float], size: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])  # (8, 3)
    vertices = corners * np.asarray(size) + np.asarray(center)
    faces = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )
    return vertices, faces


def cylinder(
    center: tuple[float, float, float], radius: float, height: float, axis: str, segments: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder along world axis `axis` ("y" or "z")."""
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)  # (S,)
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=1) * radius  # (S, 2)
    h = np.full(segments, height / 2.0)
    if axis == "z":
        bottom = np.column_stack([ring[:, 0], ring[:, 1], -h])
        top = np.column_stack([ring[:, 0], ring[:, 1], h])
    else:  # "y": the disc lies in the x-z plane (a wheel)
        bottom = np.column_stack([ring[:, 0], -h, ring[:, 1]])
        top = np.column_stack([ring[:, 0], h, ring[:, 1]])
    caps = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    caps[0, "xyz".index(axis)] = -height / 2.0
    caps[1, "xyz".index(axis)] = height / 2.0
    vertices = np.concatenate([bottom, top, caps]) + np.asarray(center)  # (2S + 2, 3)
    i = np.arange(segments)
    j = (i + 1) % segments
    sides = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
    bottom_cap = np.stack([np.full(segments, 2 * segments), j, i], 1)
    top_cap = np.stack([np.full(segments, 2 * segments + 1), i + segments, j + segments], 1)
    return vertices, np.concatenate([sides, bottom_cap, top_cap])


def _parts(camera_xyz_m: tuple[float, float, float]) -> dict[str, tuple[tuple[int, int, int], list]]:
    cx = BODY_CENTER_X_M
    plates = [box((cx, 0.0, z), PLATE_SIZE_M) for z in PLATE_HEIGHTS_M]
    standoffs = [
        cylinder((cx + sx * 0.055, sy * 0.06, 0.5 * (PLATE_HEIGHTS_M[0] + PLATE_HEIGHTS_M[-1])), 0.004,
                 PLATE_HEIGHTS_M[-1] - PLATE_HEIGHTS_M[0], "z", 8)
        for sx in (-1, 1) for sy in (-1, 1)
    ]
    wheels = [
        cylinder((0.0, side * WHEEL_SEPARATION_M / 2.0, WHEEL_RADIUS_M), WHEEL_RADIUS_M, WHEEL_WIDTH_M, "y")
        for side in (-1, 1)
    ]
    caster = [cylinder((cx - 0.05, 0.0, 0.01), 0.01, 0.012, "y", 12)]
    boards = [
        box((cx, 0.0, PLATE_HEIGHTS_M[1] + 0.012), (0.10, 0.10, 0.02)),  # OpenCR
        box((cx, 0.0, PLATE_HEIGHTS_M[2] + 0.012), (0.085, 0.056, 0.02)),  # Raspberry Pi
    ]
    battery = [box((cx, 0.0, PLATE_HEIGHTS_M[0] + 0.015), (0.09, 0.07, 0.026))]
    lidar = [
        cylinder((cx, 0.0, PLATE_HEIGHTS_M[-1] + 0.012), 0.04, 0.02, "z"),
        cylinder((cx, 0.0, PLATE_HEIGHTS_M[-1] + 0.022 + LIDAR_HEIGHT_M / 2), LIDAR_RADIUS_M, LIDAR_HEIGHT_M, "z"),
    ]
    camera = [
        box(camera_xyz_m, (0.027, 0.124, 0.030)),
        box((camera_xyz_m[0] - 0.03, 0.0, camera_xyz_m[2] - 0.008), (0.06, 0.02, 0.006)),  # bracket
    ]
    return {
        "plates": ((52, 54, 60), plates + standoffs),
        "wheels": ((24, 24, 26), wheels + caster),
        "boards": ((34, 120, 74), boards),
        "battery": ((200, 160, 40), battery),
        "lidar": ((70, 72, 80), lidar),
        "camera": ((40, 110, 220), camera),
    }


def burger_meshes(
    camera_xyz_m: tuple[float, float, float] = (0.08, 0.0, 0.16), cut_x_m: float | None = None
) -> list[TwinMesh]:
    """The twin, whole or clipped to x ≤ `cut_x_m` (parts entirely beyond the cut dropped)."""
    meshes = []
    for name, (color, parts) in _parts(camera_xyz_m).items():
        vertices_list, faces_list, offset = [], [], 0
        for vertices, faces in parts:
            if cut_x_m is not None:
                if vertices[:, 0].min() >= cut_x_m:
                    continue
                vertices = vertices.copy()
                vertices[:, 0] = np.minimum(vertices[:, 0], cut_x_m)
            vertices_list.append(vertices)
            faces_list.append(faces + offset)
            offset += len(vertices)
        if vertices_list:
            meshes.append(
                TwinMesh(
                    name,
                    np.concatenate(vertices_list).astype(np.float32),
                    np.concatenate(faces_list).astype(np.uint32),
                    color,
                )
            )
    return meshes
