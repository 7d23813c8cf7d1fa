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
- `_render_general`: any pose inside the room — where each ray leaves the room (floor, ceiling or
  a room wall: the nearest axis exit), then a 3D slab test per maze box over the pixels its
  projected corners can cover. Several times slower; used for pitched or rolled mounts, free
  snapshot poses, and as the reference the fast renderer is tested against.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.sim.geometry import CEILING_ID, FACES_PER_BOX, FLOOR_ID, MazeGeometry
from rf.sim.texture import SurfaceTexture

_NO_HIT = np.iinfo(np.int64).max
_ID_BITS = 32  # key = float32 depth bits in the high word, surface id (and a flag) in the low word
_U_ALONG_Y = 1 << 16  # flag in the id word: the surface's texture u is world y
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
    """float32 depth ≥ 0 and surface id → int64 key ordered by depth.

    On a little-endian machine the key's two int32 halves are the id (first) and the depth's
    bits (second), so both decode as strided views without any arithmetic.
    """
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
        if sys.byteorder != "little":
            raise RuntimeError("the simulated camera's depth keys assume a little-endian machine")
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
        boxes = geometry.maze.all_boxes()
        self._maze_box_count = sum(b.kind != "room" for b in boxes)
        nb = self._maze_box_count  # then the room walls: east, west, north, south
        # Surface a ray leaving the room meets, by [exit axis][ray positive along it].
        self._room_exit_ids = [
            [2 + FACES_PER_BOX * (nb + 1) + 1, 2 + FACES_PER_BOX * nb + 0],  # x: west wall's +x face, east's -x
            [2 + FACES_PER_BOX * (nb + 3) + 3, 2 + FACES_PER_BOX * (nb + 2) + 2],  # y: south's +y, north's -y
            [FLOOR_ID, CEILING_ID],
        ]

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
        g, cam = self.geometry, self.camera
        H, W = cam.height, cam.width
        R = T_world_camera.rotation().as_matrix()
        o = T_world_camera.translation()
        cam_h = o[2]
        d = R[:2, 0][None, :] * self._x_c[:, None] + R[:2, 2][None, :]  # (W, 2) horizontal ray per column
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        inv = 1.0 / d  # (W, 2)
        # 2D slab test per (column, box), one (W, B) array per axis: reductions over a length-2
        # axis are far slower in numpy than the elementwise maximum of two arrays.
        near, far = [], []
        for k in range(2):
            t_lo = (g.box_min_xy[None, :, k] - o[k]) * inv[:, k, None]  # (W, B)
            t_hi = (g.box_max_xy[None, :, k] - o[k]) * inv[:, k, None]
            near.append(np.minimum(t_lo, t_hi))
            far.append(np.maximum(t_lo, t_hi))
        t_in = np.maximum(near[0], near[1])  # (W, B)
        t_out = np.minimum(far[0], far[1])
        hit = (t_in < t_out) & (t_in > 0)
        # Entry face: the slab entered last; entering along +axis means through the min face.
        enter_y = near[1] > near[0]  # (W, B)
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
        # The id word also flags faces whose texture u runs along world y (the x faces), so the
        # per-pixel loop reads it with one comparison instead of a table gather.
        id_word = sid | (np.where(face < 2, _U_ALONG_Y, 0))
        ev_row, ev_col, ev_key = start_row[hit], cols[hit], _pack(t_in[hit], id_word[hit])
        order = np.argsort(ev_row, kind="stable")
        ev_row, ev_col, ev_key = ev_row[order], ev_col[order], ev_key[order]
        # Floor below the horizon, ceiling above: the same depth all along a row.
        y_c = self._y_c
        with np.errstate(divide="ignore"):
            t_floor = np.where(y_c > 0, cam_h / y_c, np.inf)
            t_ceil = np.where(y_c < 0, (cam_h - g.room_height_m) / y_c, np.inf)
        t_bg = np.minimum(t_floor, t_ceil).astype(np.float32)
        bg_key = np.where(np.isfinite(t_bg), _pack(t_bg, np.where(y_c > 0, FLOOR_ID, CEILING_ID)), _NO_HIT)
        scale, offset = float(self.texture.bins_per_m), float(self.texture.bin_offset)
        bx0, by0, bz0 = (np.float32(c * scale + offset) for c in (o[0], o[1], cam_h))
        bdx = (d[None, :, 0] * scale).astype(np.float32)  # (1, W) bins per metre of depth
        bdy = (d[None, :, 1] * scale).astype(np.float32)
        byc = (y_c * scale).astype(np.float32)
        depth_out = np.empty((H, W), np.float32)
        surface_out = np.empty((H, W), np.uint8) if with_surface else None
        color_out = np.empty((H, W, 3), np.uint8)
        carry = np.full(W, _NO_HIT, dtype=np.int64)  # running minimum of the rows above the block
        block = np.empty((_BLOCK_ROWS, W), dtype=np.int64)
        id_block = np.empty((_BLOCK_ROWS, W), dtype=np.int32)
        # Row blocks keep every temporary in cache (and off fresh, page-faulting allocations).
        for r0 in range(0, H, _BLOCK_ROWS):
            r1 = min(H, r0 + _BLOCK_ROWS)
            events = block[: r1 - r0]
            events.fill(_NO_HIT)
            lo, hi = np.searchsorted(ev_row, [r0, r1])
            np.minimum.at(events, (ev_row[lo:hi] - r0, ev_col[lo:hi]), ev_key[lo:hi])
            np.minimum(events[0], carry, out=events[0])
            for row in range(1, r1 - r0):  # running minimum down each column
                np.minimum(events[row - 1], events[row], out=events[row])
            carry = events[-1].copy()
            np.minimum(events, bg_key[r0:r1, None], out=events)
            halves = events.view(np.int32)  # (h, 2W): id, depth bits, id, depth bits, ...
            id_word = id_block[: r1 - r0]  # (h, W) int32; every ray meets a room wall at least
            np.copyto(id_word, halves[:, 0::2])
            u_along_y = id_word >= _U_ALONG_Y
            surface = id_word & np.int32(_U_ALONG_Y - 1)
            depth = depth_out[r0:r1]  # decoded into the output, zeroed out of range at the end
            np.copyto(depth.view(np.int32), halves[:, 1::2])
            # Hit points straight in the texture's bin coordinates, then (u, v) on each pixel's surface.
            x = bx0 + depth * bdx
            y = by0 + depth * bdy
            z = bz0 - depth * byc[r0:r1, None]
            u = np.where(u_along_y, y, x)
            v = np.where(surface < 2, y, z)  # floor/ceiling: (x, y); walls: (along, z); no top is in view
            codes = self.texture.codes_from_bins(surface.ravel(), u.ravel(), v.ravel())
            self.texture.rgb_from_codes(codes, out=color_out[r0:r1].reshape(-1, 3))
            in_range = depth >= self.min_depth_m
            in_range &= depth <= self.max_depth_m
            np.multiply(depth, in_range, out=depth)
            if surface_out is not None:
                surface_out[r0:r1] = surface
        return RenderedView(depth_m=depth_out, color=color_out, surface_id=surface_out)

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
            bs[better] = 2 + FACES_PER_BOX * b + face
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
