"""The maze as exact geometry: boxes, the table of their surfaces, distances to them.

Surface ids (used by the camera, the texture and the splat generator alike):
  0 — floor (z = 0, inside the room), 1 — ceiling (z = room height),
  2 + 5 b + f — face f of box b of `MazeConfig.all_boxes()`: f = 0 (-x), 1 (+x), 2 (-y), 3 (+y), 4 (top).
Each surface is an axis-aligned rectangle: the plane `coord[normal_axis] = offset`, spanning
`u_range` along `u_axis` and `v_range` along `v_axis` (u, v in world metres; v is z on walls).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math

import numpy as np

from rf.sim.maze import MazeConfig


class SurfaceKind(enum.IntEnum):
    FLOOR = 0
    CEILING = 1
    SIDE = 2  # vertical face of a maze wall or obstacle
    TOP = 3
    ROOM = 4  # inner face of a room wall


FLOOR_ID = 0
CEILING_ID = 1
FACES_PER_BOX = 5


def box_face_id(box_index: int, face: int) -> int:
    """Surface id of face `face` (0..4) of box `box_index`; 0 and 1 are the floor and the ceiling."""
    return 2 + FACES_PER_BOX * box_index + face


@dataclasses.dataclass(frozen=True)
class MazeGeometry:
    """Arrays describing the boxes and surfaces of one maze.

    box_min_xy, box_max_xy: (B, 2) float64; box_height_m: (B,) float64 (maze boxes, then room walls).
    For the S surfaces: kind (S,) int, normal_axis (S,) int, normal_sign (S,) float (+1/-1, pointing
    out of the solid, into free space), offset (S,), u_axis, v_axis (S,) int, u_range, v_range (S, 2),
    visible (S,) bool (faces buried in another box or outside the room are not), box_index (S,) int
    (-1 for floor/ceiling).
    """

    maze: MazeConfig
    box_min_xy: np.ndarray
    box_max_xy: np.ndarray
    box_height_m: np.ndarray
    kind: np.ndarray
    normal_axis: np.ndarray
    normal_sign: np.ndarray
    offset: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    u_range: np.ndarray
    v_range: np.ndarray
    visible: np.ndarray
    box_index: np.ndarray

    @property
    def surface_count(self) -> int:
        return int(self.kind.shape[0])

    @property
    def room_half_xy(self) -> np.ndarray:
        return np.array([self.maze.room.size_x_m / 2, self.maze.room.size_y_m / 2])

    @property
    def room_height_m(self) -> float:
        return self.maze.room.height_m

    def area(self) -> np.ndarray:
        """(S,) float64 area of each surface rectangle, m² (the floor counts box footprints too)."""
        return (self.u_range[:, 1] - self.u_range[:, 0]) * (self.v_range[:, 1] - self.v_range[:, 0])

    def surface_points(self, surface_id: np.ndarray, u_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
        """(N,) surfaces and in-plane coordinates → (N, 3) float64 world points on them."""
        p = np.empty((surface_id.shape[0], 3))
        rows = np.arange(surface_id.shape[0])
        p[rows, self.normal_axis[surface_id]] = self.offset[surface_id]
        p[rows, self.u_axis[surface_id]] = u_m
        p[rows, self.v_axis[surface_id]] = v_m
        return p

    def surface_uv(self, surface_id: np.ndarray, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) surfaces and (N, 3) world points on them → in-plane (u, v), each (N,)."""
        rows = np.arange(surface_id.shape[0])
        return points_world[rows, self.u_axis[surface_id]], points_world[rows, self.v_axis[surface_id]]

    def distance_to_surfaces(self, points_world: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """(N, 3) points → (N,) float64 distance to the nearest visible surface rectangle, metres."""
        return self.nearest_surface(points_world, chunk)[0]

    def nearest_surface(self, points_world: np.ndarray, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points → (N,) float64 distance to the nearest visible surface, and (N,) its surface id."""
        ids = np.flatnonzero(self.visible)
        out = np.empty(points_world.shape[0])
        which = np.empty(points_world.shape[0], dtype=np.int64)
        for start in range(0, points_world.shape[0], chunk):
            p = np.asarray(points_world[start : start + chunk], dtype=np.float64)  # (n, 3)
            dn = p[:, self.normal_axis[ids]] - self.offset[ids]  # (n, S)
            pu = p[:, self.u_axis[ids]]
            pv = p[:, self.v_axis[ids]]
            du = np.maximum(np.maximum(self.u_range[ids, 0] - pu, pu - self.u_range[ids, 1]), 0.0)
            dv = np.maximum(np.maximum(self.v_range[ids, 0] - pv, pv - self.v_range[ids, 1]), 0.0)
            d = np.sqrt(dn**2 + du**2 + dv**2)  # (n, S)
            nearest = d.argmin(axis=1)
            out[start : start + chunk] = d[np.arange(d.shape[0]), nearest]
            which[start : start + chunk] = ids[nearest]
        return out, which

    def circle_clearance(self, x_m: float, y_m: float, radius_m: float) -> float:
        """Gap between a floor circle and the nearest box (negative when they overlap), metres.

        Plain Python over the few boxes: called tens of times per physics step, where numpy's
        per-call overhead would dominate.
        """
        best = math.inf
        for x0, y0, x1, y1 in self._box_rects:
            dx = max(x0 - x_m, x_m - x1, 0.0)
            dy = max(y0 - y_m, y_m - y1, 0.0)
            if dx == 0.0 and dy == 0.0:  # centre inside: minus the depth below the nearest side
                d = -min(x_m - x0, x1 - x_m, y_m - y0, y1 - y_m)
            else:
                d = math.hypot(dx, dy)
            best = min(best, d)
        return best - radius_m

    @functools.cached_property
    def _box_rects(self) -> list[tuple[float, float, float, float]]:
        return [(float(a[0]), float(a[1]), float(b[0]), float(b[1])) for a, b in zip(self.box_min_xy, self.box_max_xy)]

    def point_in_solid(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) points → (N,) bool: strictly inside a box, or outside the room."""
        p = np.asarray(points_world, dtype=np.float64)
        in_xy = np.all((p[:, None, :2] > self.box_min_xy[None]) & (p[:, None, :2] < self.box_max_xy[None]), axis=2)
        in_box = in_xy & (p[:, None, 2] < self.box_height_m[None])  # (N, B)
        outside = np.any(np.abs(p[:, :2]) > self.room_half_xy, axis=1) | (p[:, 2] < 0) | (p[:, 2] > self.room_height_m)
        return in_box.any(axis=1) | outside

    def exposed(self, surface_id: np.ndarray, points_world: np.ndarray, probe_m: float = 1e-4) -> np.ndarray:
        """(N,) surfaces and (N, 3) points on them → (N,) bool: free space lies just in front of the point."""
        probe = np.array(points_world, dtype=np.float64)
        probe[np.arange(probe.shape[0]), self.normal_axis[surface_id]] += probe_m * self.normal_sign[surface_id]
        return ~self.point_in_solid(probe)


def build_geometry(maze: MazeConfig) -> MazeGeometry:
    """Derive boxes and the surface table from a maze config."""
    boxes = maze.all_boxes()
    bmin = np.array([b.min_xy for b in boxes], dtype=np.float64)
    bmax = np.array([b.max_xy for b in boxes], dtype=np.float64)
    bh = np.array([b.height_m for b in boxes], dtype=np.float64)
    hx, hy, hz = maze.room.size_x_m / 2, maze.room.size_y_m / 2, maze.room.height_m

    rows: list[tuple] = [
        # kind, normal axis, sign, offset, u axis, v axis, u range, v range, box
        (SurfaceKind.FLOOR, 2, 1.0, 0.0, 0, 1, (-hx, hx), (-hy, hy), -1),
        (SurfaceKind.CEILING, 2, -1.0, hz, 0, 1, (-hx, hx), (-hy, hy), -1),
    ]
    for b, box in enumerate(boxes):
        side = SurfaceKind.ROOM if box.kind == "room" else SurfaceKind.SIDE
        (x0, y0), (x1, y1), h = box.min_xy, box.max_xy, box.height_m
        rows += [
            (side, 0, -1.0, x0, 1, 2, (y0, y1), (0.0, h), b),
            (side, 0, 1.0, x1, 1, 2, (y0, y1), (0.0, h), b),
            (side, 1, -1.0, y0, 0, 2, (x0, x1), (0.0, h), b),
            (side, 1, 1.0, y1, 0, 2, (x0, x1), (0.0, h), b),
            (SurfaceKind.TOP, 2, 1.0, h, 0, 1, (x0, x1), (y0, y1), b),
        ]
    kind, n_axis, sign, offset, u_axis, v_axis, u_range, v_range, box_index = (np.array(c) for c in zip(*rows))
    geometry = MazeGeometry(
        maze=maze,
        box_min_xy=bmin,
        box_max_xy=bmax,
        box_height_m=bh,
        kind=kind.astype(np.int64),
        normal_axis=n_axis.astype(np.int64),
        normal_sign=sign.astype(np.float64),
        offset=offset.astype(np.float64),
        u_axis=u_axis.astype(np.int64),
        v_axis=v_axis.astype(np.int64),
        u_range=u_range.astype(np.float64),
        v_range=v_range.astype(np.float64),
        visible=np.ones(len(rows), dtype=bool),
        box_index=box_index.astype(np.int64),
    )
    return dataclasses.replace(geometry, visible=_visible_faces(geometry))


def _visible_faces(g: MazeGeometry, samples: int = 7) -> np.ndarray:
    """A face is visible when any point of a `samples`² grid on it has free space in front."""
    f = (np.arange(samples) + 0.5) / samples
    fu, fv = (a.ravel() for a in np.meshgrid(f, f))  # (M,)
    ids = np.repeat(np.arange(g.surface_count), fu.shape[0])  # (S·M,)
    u = g.u_range[ids, 0] + np.tile(fu, g.surface_count) * (g.u_range[ids, 1] - g.u_range[ids, 0])
    v = g.v_range[ids, 0] + np.tile(fv, g.surface_count) * (g.v_range[ids, 1] - g.v_range[ids, 0])
    free = g.exposed(ids, g.surface_points(ids, u, v))
    return free.reshape(g.surface_count, -1).any(axis=1)
