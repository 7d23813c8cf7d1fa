"""Exact RGB-D rendering of the maze by analytic ray casting.

Rays are parametrised by depth: pixel (u, v) looks along `d = ((u − cx)/fx, (v − cy)/fy, 1)` in the
optical frame, so the hit at `o + t R d` has depth exactly `t`.

Two renderers give the same images:
- `_render_level` (the robot's case: camera y axis pointing straight down, i.e. no pitch or roll,
  and the camera below every maze box top): `rf.sim.level_kernel.render_level`, one numba kernel
  doing a 2D ray cast per image column and choosing wall vs floor/ceiling per row.
- `_render_general`: any pose inside the room — where each ray leaves the room (floor, ceiling or
  a room wall: the nearest axis exit), then a 3D slab test per maze box over the pixels its
  projected corners can cover, in numpy (colours from the same compiled texture lookup). 17–25x
  slower; used for pitched or rolled mounts, free snapshot poses, and as the independent reference
  the fast renderer is tested against.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.sim.geometry import CEILING_ID, FLOOR_ID, MazeGeometry, box_face_id
from rf.sim.level_kernel import render_level
from rf.sim.texture import SurfaceTexture

_LEVEL_TOLERANCE = 1e-9


@dataclasses.dataclass(frozen=True)
class RenderedView:
    """One rendered view.

    depth_m:    (H, W) float32 depth along the optical axis, metres; 0 = no reading (out of range).
    color:      (H, W, 3) uint8 RGB.
    surface_id: (H, W) uint8 surface hit by each pixel's ray (see rf.sim.geometry), when asked for.
    """

    depth_m: np.ndarray
    color: np.ndarray
    surface_id: np.ndarray | None


class SimCamera:
    """Renders depth, colour and surface ids of the maze seen from a camera pose."""

    def __init__(
        self,
        geometry: MazeGeometry,
        texture: SurfaceTexture,
        camera: PinholeCamera,
        min_depth_m: float = 0.1,
        max_depth_m: float = 2.5,
    ) -> None:
        if not 0 <= min_depth_m < max_depth_m:
            raise ValueError(f"depth range must satisfy 0 <= min < max, got {min_depth_m}..{max_depth_m}")
        self.geometry = geometry
        self.texture = texture
        self.camera = camera
        self.min_depth_m = float(min_depth_m)
        self.max_depth_m = float(max_depth_m)
        self._x_c = ((np.arange(camera.width) - camera.cx) / camera.fx).astype(np.float64)  # (W,)
        self._y_c = ((np.arange(camera.height) - camera.cy) / camera.fy).astype(np.float64)  # (H,)
        # Geometry boxes are the maze's (in file order), then the room walls: east, west, north, south.
        self._maze_box_count = nb = len(geometry.maze.boxes)
        maze_heights = geometry.box_height_m[:nb]
        self._lowest_box_top_m = float(maze_heights.min()) if nb else geometry.room_height_m
        # Surface a ray leaving the room meets, by [exit axis][ray positive along it].
        self._room_exit_ids = [
            [box_face_id(nb + 1, 1), box_face_id(nb, 0)],  # x: west wall's +x face, east's -x
            [box_face_id(nb + 3, 3), box_face_id(nb + 2, 2)],  # y: south's +y, north's -y
            [FLOOR_ID, CEILING_ID],
        ]
        self._warm_up()

    def render(self, T_world_camera: vtf.SE3, with_surface: bool = False) -> RenderedView:
        """Exact view from `T_world_camera` (optical frame), by the fastest renderer that applies.

        `with_surface` also returns the surface id of every pixel (tests, debugging).
        """
        R = T_world_camera.rotation().as_matrix()
        o = T_world_camera.translation()
        height = float(o[2])
        if np.any(np.abs(o[:2]) >= self.geometry.room_half_xy) or not 0.0 < height < self.geometry.room_height_m:
            raise ValueError(f"camera position {np.round(o, 3).tolist()} is outside the room")
        level = abs(R[2, 1] + 1.0) < _LEVEL_TOLERANCE
        if level and 0.0 < height < self._lowest_box_top_m:
            return self._render_level(T_world_camera, with_surface)
        return self._render_general(T_world_camera, with_surface)

    # -- the robot's case ------------------------------------------------------------------------
    def _render_level(self, T_world_camera: vtf.SE3, with_surface: bool = False) -> RenderedView:
        cam = self.camera
        R = T_world_camera.rotation().as_matrix()
        ray_xy = np.ascontiguousarray(R[:2, 0][None, :] * self._x_c[:, None] + R[:2, 2][None, :])  # (W, 2)
        depth = np.empty((cam.height, cam.width), np.float32)
        color = np.empty((cam.height, cam.width, 3), np.uint8)
        surface = np.empty((cam.height, cam.width) if with_surface else (0, 0), np.uint8)
        self._level_kernel(T_world_camera.translation(), ray_xy, self._y_c, depth, color, surface)
        return RenderedView(depth_m=depth, color=color, surface_id=surface if with_surface else None)

    def _level_kernel(
        self, o_world: np.ndarray, ray_xy: np.ndarray, y_c: np.ndarray, depth: np.ndarray, color: np.ndarray, surface: np.ndarray
    ) -> None:
        g, cam = self.geometry, self.camera
        render_level(
            np.asarray(o_world, np.float64), ray_xy, y_c, float(cam.fy), float(cam.cy),
            g.box_min_xy, g.box_max_xy, g.box_height_m, float(g.room_height_m),
            *self.texture.tables,
            self.min_depth_m, self.max_depth_m, depth, color, surface,
        )  # fmt: skip

    def _warm_up(self) -> None:
        """Load (or, the first time on a machine, compile) the level kernel now, on a 1×1 image.

        Otherwise the first frame would carry it — ~0.3 s from numba's disk cache, ~2 s cold
        (bench/bench_sim.py) — arriving late and stalling the camera thread; construction (at
        `SimWorld`/`SimLink` creation, before `start`) has no deadline. The argument types, not the
        sizes, select the compiled version, so the tiny image loads the one every frame uses.
        """
        o = np.array([0.0, 0.0, 0.5 * self._lowest_box_top_m])
        one = np.ones((1, 2))
        self._level_kernel(
            o, one, np.zeros(1), np.empty((1, 1), np.float32), np.empty((1, 1, 3), np.uint8), np.empty((0, 0), np.uint8)
        )

    # -- any pose ---------------------------------------------------------------------------------
    def _render_general(self, T_world_camera: vtf.SE3, with_surface: bool = False) -> RenderedView:
        g, cam = self.geometry, self.camera
        H, W = cam.height, cam.width
        R = T_world_camera.rotation().as_matrix()
        o = T_world_camera.translation()
        x_c, y_c = self._x_c[None, :], self._y_c[:, None]
        # World ray per pixel as three (H, W) planes (t = depth); component planes keep every
        # operation below a plain elementwise one.
        r = [(R[k, 0] * x_c + R[k, 1] * y_c + R[k, 2]).astype(np.float32) for k in range(3)]
        for comp in r:
            comp[np.abs(comp) < 1e-12] = 1e-12
        inv = [1.0 / comp for comp in r]
        o32 = o.astype(np.float32)
        # Inside the room: the ray leaves it through the floor, the ceiling or a room wall, at the
        # nearest of the three axes' exit distances.
        hx, hy = g.room_half_xy
        bounds = ((-hx, hx), (-hy, hy), (0.0, g.room_height_m))
        best_t = np.full((H, W), np.inf, np.float32)
        best_s = np.zeros((H, W), np.intp)
        for k, (lo, hi) in enumerate(bounds):
            positive = r[k] > 0
            t_k = np.where(positive, np.float32(hi) - o32[k], np.float32(lo) - o32[k]) * inv[k]
            closer = t_k < best_t
            best_t = np.where(closer, t_k, best_t)
            exit_ids = self._room_exit_ids[k]
            best_s = np.where(closer, np.where(positive, exit_ids[1], exit_ids[0]), best_s)
        for b in range(self._maze_box_count):
            box_lo = np.array([*g.box_min_xy[b], 0.0], np.float32)
            box_hi = np.array([*g.box_max_xy[b], g.box_height_m[b]], np.float32)
            rows, cols = self._pixel_bounds(box_lo, box_hi, R, o)
            if rows is None:
                continue
            t_in = t_out = None
            for k in range(3):
                inv_k = inv[k][rows, cols]
                t1 = (box_lo[k] - o32[k]) * inv_k
                t2 = (box_hi[k] - o32[k]) * inv_k
                near, far = np.minimum(t1, t2), np.maximum(t1, t2)
                if t_in is None:
                    t_in, t_out, hit_axis = near, far, np.zeros(near.shape, np.intp)
                else:
                    hit_axis = np.where(near > t_in, k, hit_axis)
                    t_in, t_out = np.maximum(t_in, near), np.minimum(t_out, far)
            bt = best_t[rows, cols]
            better = (t_in < t_out) & (t_in > 0) & (t_in < bt)
            # Entry face: along +axis enters through the min face (x: 0, y: 2); z: the top (4).
            axis = hit_axis[better]
            sign_pos = np.stack([r[k][rows, cols][better] > 0 for k in range(3)])[axis, np.arange(axis.shape[0])]
            face = np.where(axis == 2, 4, 2 * axis + np.where(sign_pos, 0, 1))
            bt[better] = t_in[better]
            best_t[rows, cols] = bt
            bs = best_s[rows, cols]
            bs[better] = box_face_id(b, face)
            best_s[rows, cols] = bs
        depth = best_t
        p = np.stack([o32[k] + depth * r[k] for k in range(3)], axis=-1)  # (H, W, 3)
        best_s = best_s.ravel()
        u, v = g.surface_uv(best_s, p.reshape(-1, 3))
        color = self.texture.rgb(best_s, u, v).reshape(H, W, 3)
        depth = np.where((depth >= self.min_depth_m) & (depth <= self.max_depth_m), depth, np.float32(0.0))
        surface = best_s.reshape(H, W).astype(np.uint8) if with_surface else None
        return RenderedView(depth_m=depth, color=color, surface_id=surface)

    def _pixel_bounds(
        self, box_lo: np.ndarray, box_hi: np.ndarray, R: np.ndarray, o: np.ndarray
    ) -> tuple[slice, slice] | tuple[None, None]:
        """Pixel rows/columns a box can cover (all of them when it reaches behind the camera)."""
        cam = self.camera
        corners = np.array(np.meshgrid(*zip(box_lo, box_hi), indexing="ij")).reshape(3, -1).T  # (8, 3)
        pc = (corners - o) @ R  # (8, 3) in the optical frame
        if np.all(pc[:, 2] <= 0):
            return None, None
        if np.any(pc[:, 2] <= 1e-6):
            return slice(0, cam.height), slice(0, cam.width)
        u = cam.fx * pc[:, 0] / pc[:, 2] + cam.cx
        v = cam.fy * pc[:, 1] / pc[:, 2] + cam.cy
        u0, u1 = max(0, int(np.floor(u.min()))), min(cam.width, int(np.ceil(u.max())) + 1)
        v0, v1 = max(0, int(np.floor(v.min()))), min(cam.height, int(np.ceil(v.max())) + 1)
        if u0 >= u1 or v0 >= v1:
            return None, None
        return slice(v0, v1), slice(u0, u1)
