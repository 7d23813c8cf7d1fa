"""The Burger (`burger_model`) as coloured triangle meshes in the base frame: the viser twin and
the WebXR page's twin (served as JSON) are these meshes.

`burger_meshes(cut_x_m=...)` returns the model clipped to the half-space x ≤ cut: clamping x of
every vertex of a convex solid onto the cut plane gives exactly that solid's intersection with
the half-space, its flat face on the plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rf.robot.burger_model import DEFAULT_CAMERA_XYZ_M, Box, Solid, burger_parts


@dataclasses.dataclass(frozen=True)
class TwinMesh:
    name: str
    vertices: np.ndarray  # (V, 3) float32 base frame, metres
    faces: np.ndarray  # (F, 3) uint32, counter-clockwise seen from outside
    color: tuple[int, int, int]

    def as_json(self) -> dict:
        return {"name": self.name, "rgb": list(self.color),
                "vertices_m": self.vertices.round(5).ravel().tolist(), "faces": self.faces.ravel().tolist()}


def box(center: tuple[float, float, float], size: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])  # (8, 3)
    vertices = corners * np.asarray(size) + np.asarray(center)
    faces = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    )  # fmt: skip
    return vertices, faces


def cylinder(
    center: tuple[float, float, float], radius: float, height: float, axis: str, segments: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder along base axis `axis` ("x", "y" or "z")."""
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)  # (S,)
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=1) * radius  # (S, 2)
    h = np.full(segments, height / 2.0)
    bottom = np.column_stack([ring[:, 0], ring[:, 1], -h])  # built along z, then permuted
    top = np.column_stack([ring[:, 0], ring[:, 1], h])
    caps = np.array([[0.0, 0.0, -height / 2.0], [0.0, 0.0, height / 2.0]])
    local = np.concatenate([bottom, top, caps])  # (2S + 2, 3)
    # A cyclic permutation keeps the winding: local z becomes `axis`.
    perm = {"z": [0, 1, 2], "x": [2, 0, 1], "y": [1, 2, 0]}[axis]
    vertices = local[:, perm] + np.asarray(center)
    i = np.arange(segments)
    j = (i + 1) % segments
    sides = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
    bottom_cap = np.stack([np.full(segments, 2 * segments), j, i], 1)
    top_cap = np.stack([np.full(segments, 2 * segments + 1), i + segments, j + segments], 1)
    return vertices, np.concatenate([sides, bottom_cap, top_cap])


def _triangulate(solid: Solid) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(solid, Box):
        return box(solid.center_m, solid.size_m)
    segments = 24 if solid.radius_m > 0.008 else 8
    return cylinder(solid.center_m, solid.radius_m, solid.length_m, solid.axis, segments)


def burger_meshes(
    camera_xyz_m: tuple[float, float, float] = DEFAULT_CAMERA_XYZ_M, cut_x_m: float | None = None
) -> list[TwinMesh]:
    """The twin, whole or clipped to x ≤ `cut_x_m` (solids entirely beyond the cut dropped)."""
    meshes = []
    for part in burger_parts(camera_xyz_m):
        vertices_list, faces_list, offset = [], [], 0
        for solid in part.solids:
            vertices, faces = _triangulate(solid)
            if cut_x_m is not None:
                if vertices[:, 0].min() >= cut_x_m:
                    continue
                vertices = vertices.copy()
                vertices[:, 0] = np.minimum(vertices[:, 0], cut_x_m)
            vertices_list.append(vertices)
            faces_list.append(faces + offset)
            offset += len(vertices)
        if vertices_list:
            meshes.append(TwinMesh(part.name, np.concatenate(vertices_list).astype(np.float32),
                                   np.concatenate(faces_list).astype(np.uint32), part.rgb))
    return meshes
