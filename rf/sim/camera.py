"""Exact RGB-D rendering of the maze by analytic ray casting.

Rays are parametrised by depth: pixel (u, v) looks along `d = ((u − cx)/fx, (v − cy)/fy, 1)` in the
optical frame, so the hit at `o + t R d` has depth exactly `t`.

Two renderers give the same images:
- `_render_level` (the robot's case: camera y axis pointing straight down, i.e. no pitch or roll,
  and the camera below every maze box top). A column of such a camera is a vertical fan of rays
  with one horizontal direction, so one 2D slab test per (column, box) gives the depth `t_in` of
  the box face it meets; that face covers every row from the one grazing the box top downwards.
  Each (column, box) becomes one "starting row" event holding (depth, surface) packed into an
  int64 whose order is the depth's (positive float32 bits sort like the floats); a running minimum
  down the rows paints every face, and the floor/ceiling depth (constant along a row) closes it.
- `_render_general`: any pose — a 3D slab test per box over all pixels, plus floor and ceiling.
  Several times slower; used for pitched mounts, free snapshot poses and as the reference.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.sim.geometry import CEILING_ID, FACES_PER_BOX, FLOOR_ID, MazeGeometry
from rf.sim.texture import SurfaceTexture

_NO_HIT = np.iinfo(np.int64).max
_ID_BITS = 8
_LEVEL_TOLERANCE = 1e-9
_BLOCK_ROWS = 48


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


def _pack(depth_m: np.ndarray, surface_id: np.ndarray) -> np.ndarray:
    """float32 depth ≥ 0 and surface id → int64 key ordered by depth."""
    bits = np.ascontiguousarray(depth_m, dtype=np.float32).view(np.int32).astype(np.int64)
    return (bits << _ID_BITS) | surface_id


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
        if geometry.surface_count >= 1 << _ID_BITS:
            raise ValueError(f"{geometry.surface_count} surfaces do not fit the renderer's {_ID_BITS}-bit ids")
        if not 0 <= min_depth_m < max_depth_m:
            raise ValueError(f"depth range must satisfy 0 <= min < max, got {min_depth_m}..{max_depth_m}")
        self.geometry = geometry
        self.texture = texture
        self.camera = camera
        self.min_depth_m = float(min_depth_m)
        self.max_depth_m = float(max_depth_m)
        self._x_c = ((np.arange(camera.width) - camera.cx) / camera.fx).astype(np.float64)  # (W,)
        self._y_c = ((np.arange(camera.height) - camera.cy) / camera.fy).astype(np.float64)  # (H,)
        self._cols = np.arange(camera.width)
        maze_heights = geometry.box_height_m[[b.kind != "room" for b in geometry.maze.all_boxes()]]
        self._lowest_box_top_m = float(maze_heights.min()) if maze_heights.size else geometry.room_height_m
        self._u_is_x = geometry.u_axis == 0  # (S,) u is world x (else y)

    def render(self, T_world_camera: vtf.SE3, with_surface: bool = False) -> RenderedView:
        """Exact view from `T_world_camera` (optical frame), by the fastest renderer that applies.

        `with_surface` also returns the surface id of every pixel (tests, debugging).
        """
        R = T_world_camera.rotation().as_matrix()
        height = float(T_world_camera.translation()[2])
        level = abs(R[2, 1] + 1.0) < _LEVEL_TOLERANCE
        if level and 0.0 < height < self._lowest_box_top_m:
            return self._render_level(T_world_camera, with_surface)
        return self._render_general(T_world_camera, with_surface)

    # -- the robot's case ------------------------------------------------------------------------
    def _render_level(self, T_world_camera: vtf.SE3, with_surface: bool = False) -> RenderedView:
        g, cam = self.geometry, self.camera
        H, W = cam.height, cam.width
        R = T_world_camera.rotation().as_matrix()
        o = T_world_camera.translation()
        cam_h = o[2]
        d = R[:2, 0][None, :] * self._x_c[:, None] + R[:2, 2][None, :]  # (W, 2) horizontal ray per column
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        inv = 1.0 / d  # (W, 2)
        t_lo = (g.box_min_xy[None] - o[None, None, :2]) * inv[:, None, :]  # (W, B, 2)
        t_hi = (g.box_max_xy[None] - o[None, None, :2]) * inv[:, None, :]
        t_near = np.minimum(t_lo, t_hi)
        t_far = np.maximum(t_lo, t_hi)
        t_in = t_near.max(axis=2)  # (W, B)
        t_out = t_far.min(axis=2)
        hit = (t_in < t_out) & (t_in > 0)
        # Entry face: the slab entered last; entering along +axis means through the min face.
        enter_y = t_near[..., 1] > t_near[..., 0]  # (W, B)
        positive = np.where(enter_y, d[:, None, 1] > 0, d[:, None, 0] > 0)
        face = np.where(enter_y, 2, 0) + np.where(positive, 0, 1)
        sid = 2 + FACES_PER_BOX * np.arange(g.box_min_xy.shape[0])[None, :] + face  # (W, B)
        # First row whose ray meets the face below the box top: y_c ≥ (cam_h − h) / t_in.
        with np.errstate(divide="ignore", invalid="ignore"):
            threshold = (cam_h - g.box_height_m[None, :]) / t_in
        start_row = np.ceil(cam.cy + cam.fy * threshold)
        hit &= start_row < H
        start_row = np.clip(start_row, 0, H).astype(np.int64)
        cols = np.broadcast_to(self._cols[:, None], hit.shape)
        ev_row, ev_col, ev_key = start_row[hit], cols[hit], _pack(t_in[hit], sid[hit])
        order = np.argsort(ev_row, kind="stable")
        ev_row, ev_col, ev_key = ev_row[order], ev_col[order], ev_key[order]
        # Floor below the horizon, ceiling above: the same depth all along a row.
        y_c = self._y_c
        with np.errstate(divide="ignore"):
            t_floor = np.where(y_c > 0, cam_h / y_c, np.inf)
            t_ceil = np.where(y_c < 0, (cam_h - g.room_height_m) / y_c, np.inf)
        t_bg = np.minimum(t_floor, t_ceil).astype(np.float32)
        bg_key = np.where(np.isfinite(t_bg), _pack(t_bg, np.where(y_c > 0, FLOOR_ID, CEILING_ID)), _NO_HIT)
        df = d.astype(np.float32)
        y_c32 = y_c.astype(np.float32)
        depth_out = np.empty((H, W), np.float32)
        surface_out = np.empty((H, W), np.uint8) if with_surface else None
        color_out = np.empty((H, W, 3), np.uint8)
        carry = np.full(W, _NO_HIT, dtype=np.int64)  # running minimum of the rows above the block
        # Row blocks keep every temporary in cache (and off fresh, page-faulting allocations).
        for r0 in range(0, H, _BLOCK_ROWS):
            r1 = min(H, r0 + _BLOCK_ROWS)
            events = np.full((r1 - r0, W), _NO_HIT, dtype=np.int64)
            lo, hi = np.searchsorted(ev_row, [r0, r1])
            np.minimum.at(events, (ev_row[lo:hi] - r0, ev_col[lo:hi]), ev_key[lo:hi])
            np.minimum(events[0], carry, out=events[0])
            for row in range(1, r1 - r0):  # running minimum down each column
                np.minimum(events[row - 1], events[row], out=events[row])
            carry = events[-1].copy()
            np.minimum(events, bg_key[r0:r1, None], out=events)
            surface = events & ((1 << _ID_BITS) - 1)  # (h, W)
            np.right_shift(events, _ID_BITS, out=events)
            depth = events.astype(np.int32).view(np.float32)  # (h, W)
            # Hit points, then the texture's (u, v) on each pixel's surface.
            x = np.float32(o[0]) + depth * df[None, :, 0]
            y = np.float32(o[1]) + depth * df[None, :, 1]
            z = np.float32(cam_h) - depth * y_c32[r0:r1, None]
            u = np.where(np.take(self._u_is_x, surface), x, y)
            v = np.where(surface < 2, y, z)  # floor/ceiling: (x, y); walls: (along, z); no top is in view
            self.texture.rgb(surface.ravel(), u.ravel(), v.ravel(), out=color_out[r0:r1].reshape(-1, 3))
            in_range = depth >= self.min_depth_m
            in_range &= depth <= self.max_depth_m
            np.multiply(depth, in_range, out=depth_out[r0:r1])
            if surface_out is not None:
                surface_out[r0:r1] = surface
        return RenderedView(depth_m=depth_out, color=color_out, surface_id=surface_out)

    # -- any pose ---------------------------------------------------------------------------------
    def _render_general(self, T_world_camera: vtf.SE3, with_surface: bool = False) -> RenderedView:
        g, cam = self.geometry, self.camera
        H, W = cam.height, cam.width
        R = T_world_camera.rotation().as_matrix()
        o = T_world_camera.translation()
        d_cam = np.stack(np.broadcast_arrays(self._x_c[None, :], self._y_c[:, None], 1.0), axis=-1)  # (H, W, 3)
        r = (d_cam.reshape(-1, 3) @ R.T)  # (N, 3) world ray per pixel, t = depth
        r = np.where(np.abs(r) < 1e-12, 1e-12, r)
        inv = 1.0 / r
        best_t = np.full(r.shape[0], np.inf)
        best_s = np.zeros(r.shape[0], dtype=np.int64)
        with np.errstate(invalid="ignore", divide="ignore"):
            t_floor = np.where(r[:, 2] < 0, -o[2] * inv[:, 2], np.inf)
            t_ceil = np.where(r[:, 2] > 0, (g.room_height_m - o[2]) * inv[:, 2], np.inf)
        for t_plane, sid in ((t_floor, FLOOR_ID), (t_ceil, CEILING_ID)):
            better = (t_plane > 0) & (t_plane < best_t)
            best_t[better], best_s[better] = t_plane[better], sid
        for b in range(g.box_min_xy.shape[0]):
            lo = np.array([*g.box_min_xy[b], 0.0])
            hi = np.array([*g.box_max_xy[b], g.box_height_m[b]])
            t1 = (lo - o) * inv  # (N, 3)
            t2 = (hi - o) * inv
            t_near = np.minimum(t1, t2)
            t_in = t_near.max(axis=1)
            t_out = np.maximum(t1, t2).min(axis=1)
            better = (t_in < t_out) & (t_in > 0) & (t_in < best_t)
            axis = t_near[better].argmax(axis=1)  # 0 x, 1 y, 2 z (top: rays from above only)
            positive = r[better, axis] > 0
            face = np.where(axis == 2, 4, 2 * axis + np.where(positive, 0, 1))
            best_t[better] = t_in[better]
            best_s[better] = 2 + FACES_PER_BOX * b + face
        depth = np.where(np.isfinite(best_t), best_t, 0.0).astype(np.float32).reshape(H, W)
        surface = best_s.reshape(H, W)
        p = o[None, :] + best_t[:, None] * r  # (N, 3)
        p = np.where(np.isfinite(p), p, 0.0)
        u, v = g.surface_uv(best_s, p)
        color = self.texture.rgb(best_s, u, v).reshape(H, W, 3)
        depth = np.where((depth >= self.min_depth_m) & (depth <= self.max_depth_m), depth, np.float32(0.0))
        return RenderedView(depth_m=depth, color=color, surface_id=surface.astype(np.uint8) if with_surface else None)
