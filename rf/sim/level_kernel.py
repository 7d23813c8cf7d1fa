"""The level camera's renderer as one compiled kernel: exact depth, surface id and colour per pixel.

A level camera (optical y axis straight down) below every maze box top sees only vertical walls,
the floor and the ceiling. All rays of an image column share one horizontal direction, so:
- per (column, box), a 2D slab test gives the depth `t_in` of the face the column's rays meet; that
  face covers every row from the one grazing the box top downwards (the "start row");
- per row, the floor (below the horizon) or ceiling (above) lies at one depth along the whole row;
- per pixel, the nearest of the faces started at or above its row and the row's floor/ceiling wins.
The kernel buckets the (column, box) hits by start row (a counting sort), walks the rows top to
bottom keeping each column's nearest face so far, and colours every pixel from its hit point with
`texture_code`, the texture the splats use. Depths are compared as float32 (the output's
precision) with ties going to the smaller id word, as the numpy renderer this replaced did.
"""

from __future__ import annotations

import math

import numpy as np

from rf.sim.geometry import CEILING_ID, FACES_PER_BOX, FLOOR_ID
from rf.jit import jit
from rf.sim.texture import grain_factor, grained, texture_code

U_ALONG_Y = 1 << 16  # flag in a face's id word: its texture u is world y (the x faces)
_TINY = 1e-12  # ray components closer to 0 than this are nudged to it (no division by zero)


@jit
def render_level(
    o_world: np.ndarray,
    ray_xy: np.ndarray,
    y_c: np.ndarray,
    fy: float,
    cy: float,
    box_min_xy: np.ndarray,
    box_max_xy: np.ndarray,
    box_height_m: np.ndarray,
    room_height_m: float,
    table_u: np.ndarray,
    table_v: np.ndarray,
    n_bins: int,
    lut: np.ndarray,
    bins_per_m: np.float32,
    bin_offset: np.float32,
    grain_bins: float,
    grain_amp: float,
    min_depth_m: float,
    max_depth_m: float,
    depth_out: np.ndarray,
    color_out: np.ndarray,
    surface_out: np.ndarray,
) -> None:
    """Render into the preallocated outputs.

    o_world:      (3,) float64 camera centre, world metres (0 < z < the lowest box top).
    ray_xy:       (W, 2) float64 world (x, y) of each column's rays per metre of depth.
    y_c:          (H,) float64 (row − cy) / fy: the rays' drop per metre of depth.
    box_*:        (B, 2), (B, 2), (B,) float64 maze boxes then room walls (rf.sim.geometry).
    table_u … grain_amp: `SurfaceTexture.tables`, in order (bins_per_m, bin_offset float32).
    depth_out:    (H, W) float32 depth, metres, 0 outside [min_depth_m, max_depth_m].
    color_out:    (H, W, 3) uint8 RGB.
    surface_out:  (H, W) uint8 surface ids, or (0, 0) when not wanted.
    """
    H, W = depth_out.shape
    B = box_height_m.shape[0]
    ox, oy, cam_h = o_world[0], o_world[1], o_world[2]
    # (column, box) hits: start row, float32 depth, id word; -1 = the column misses the box.
    ev_row = np.full(W * B, -1, np.int64)
    ev_t = np.empty(W * B, np.float32)
    ev_word = np.empty(W * B, np.int32)
    row_count = np.zeros(H + 1, np.int64)
    bdx = np.empty(W, np.float32)  # per column: texture bins per metre of depth
    bdy = np.empty(W, np.float32)
    for c in range(W):
        dx, dy = ray_xy[c, 0], ray_xy[c, 1]
        if abs(dx) < _TINY:
            dx = _TINY
        if abs(dy) < _TINY:
            dy = _TINY
        bdx[c], bdy[c] = np.float32(dx * bins_per_m), np.float32(dy * bins_per_m)
        inv_x, inv_y = 1.0 / dx, 1.0 / dy
        for b in range(B):
            tx0, tx1 = (box_min_xy[b, 0] - ox) * inv_x, (box_max_xy[b, 0] - ox) * inv_x
            ty0, ty1 = (box_min_xy[b, 1] - oy) * inv_y, (box_max_xy[b, 1] - oy) * inv_y
            near_x, far_x = min(tx0, tx1), max(tx0, tx1)
            near_y, far_y = min(ty0, ty1), max(ty0, ty1)
            t_in, t_out = max(near_x, near_y), min(far_x, far_y)
            if not (t_in < t_out and t_in > 0.0):
                continue
            # First row whose ray meets the face below the box top: y_c ≥ (cam_h − h) / t_in.
            start = math.ceil(cy + fy * ((cam_h - box_height_m[b]) / t_in))
            if start >= H:
                continue
            # Entry face: the slab entered last; entering along +axis means through its min face.
            if near_y > near_x:
                face = 2 if dy > 0 else 3
            else:
                face = 0 if dx > 0 else 1
            word = 2 + FACES_PER_BOX * b + face
            if face < 2:
                word |= U_ALONG_Y
            e = c * B + b
            ev_row[e] = max(start, 0)
            ev_t[e] = np.float32(t_in)
            ev_word[e] = word
            row_count[ev_row[e] + 1] += 1
    # Counting sort of the hits by start row: row r's hits are order[first[r]:first[r + 1]].
    first = np.cumsum(row_count)
    fill = first[:H].copy()
    order = np.empty(first[H], np.int64)
    for e in range(W * B):
        r = ev_row[e]
        if r >= 0:
            order[fill[r]] = e
            fill[r] += 1

    near_t = np.full(W, np.inf, np.float32)  # per column: the nearest face started so far
    near_word = np.zeros(W, np.int32)
    with_surface = surface_out.shape[0] > 0
    bx0 = np.float32(ox * bins_per_m + bin_offset)  # camera centre in texture bins
    by0 = np.float32(oy * bins_per_m + bin_offset)
    bz0 = np.float32(cam_h * bins_per_m + bin_offset)
    lo, hi = np.float32(min_depth_m), np.float32(max_depth_m)
    for r in range(H):
        for k in range(first[r], first[r + 1]):
            e = order[k]
            c = e // B
            t, word = ev_t[e], ev_word[e]
            if t < near_t[c] or (t == near_t[c] and word < near_word[c]):
                near_t[c], near_word[c] = t, word
        # Floor below the horizon, ceiling above: one depth along the row (none on the horizon).
        if y_c[r] > 0.0:
            t_bg, word_bg = np.float32(cam_h / y_c[r]), np.int32(FLOOR_ID)
        elif y_c[r] < 0.0:
            t_bg, word_bg = np.float32((cam_h - room_height_m) / y_c[r]), np.int32(CEILING_ID)
        else:
            t_bg, word_bg = np.float32(np.inf), np.int32(FLOOR_ID)
        bzc = np.float32(y_c[r] * bins_per_m)
        for c in range(W):
            t, word = near_t[c], near_word[c]
            if t_bg < t or (t_bg == t and word_bg < word):
                t, word = t_bg, word_bg
            surface = word & (U_ALONG_Y - 1)
            # The hit point in texture bins, then (u, v) on its surface: floor/ceiling (x, y),
            # walls (along, z); no box top is in view.
            x = bx0 + t * bdx[c]
            y = by0 + t * bdy[c]
            z = bz0 - t * bzc
            u = y if word >= U_ALONG_Y else x
            v = y if surface < 2 else z
            code = texture_code(table_u, table_v, n_bins, surface, u, v)
            f = grain_factor(surface, u, v, grain_bins, grain_amp)
            color_out[r, c, 0] = grained(lut[code, 0], f)
            color_out[r, c, 1] = grained(lut[code, 1], f)
            color_out[r, c, 2] = grained(lut[code, 2], f)
            depth_out[r, c] = t if lo <= t <= hi else np.float32(0.0)
            if with_surface:
                surface_out[r, c] = surface
