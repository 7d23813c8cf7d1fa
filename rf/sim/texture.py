"""The one procedural texture of the maze: (surface id, in-plane u, v in metres) → RGB.

Both the splat generator and the simulated camera colour points with `SurfaceTexture.rgb`, so the
Gaussians and the live points of one spot agree to the bit. The texture is a per-surface pattern
of a few binary features of (u, v) — checker parity of ⌊u/Pu⌋ + ⌊v/Pv⌋, "on a grid line", "inside
a horizontal band", and the floor quadrant (signs of x and y) — looked up in a small table of
colours made once from the config. Per pixel that is a handful of comparisons and one gather,
which is what keeps a 720p colour image within the camera's frame budget.

Floor: checker tiles with a dark grid, each quadrant tinted its own way (position reads from
colour). Maze walls/obstacles: their own hue, light/dark vertical stripes every `wall_stripe_m`
with tick lines and a pale band at camera height. Room walls: one hue per side, lines every
`room_stripe_m`, darker above 1 m. Ceiling: a grey grid. x faces, y faces and tops are shaded
differently so box edges read.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from rf.sim.geometry import MazeGeometry, SurfaceKind

_OFF = 1e-9  # inverse period of a feature that never changes across the room

# Per-quadrant floor tint (added RGB), quadrant index = (x > 0) + 2 (y > 0).
_FLOOR_QUADRANT_TINT = np.array([[-0.06, -0.02, 0.08], [0.08, -0.02, -0.04], [-0.04, 0.06, 0.02], [0.08, 0.05, -0.06]])
_CODES_PER_SURFACE = 32  # parity (16) | line (8) | band (4) | quadrant (1..3)


class SurfaceTexture:
    """Texture parameters of every surface of one maze; `rgb` evaluates the texture."""

    def __init__(self, geometry: MazeGeometry) -> None:
        tex = geometry.maze.texture
        shade = tex.face_shade
        S = geometry.surface_count
        inv_pu = np.full(S, _OFF)  # 1/m, checker and grid-line frequency along u
        inv_pv = np.full(S, _OFF)
        band = np.full((S, 2), np.nan)  # v range of the pale band
        base = np.zeros((S, 3))
        checker_amp = np.zeros(S)
        line_amp = np.zeros(S)
        boxes = geometry.maze.all_boxes()
        for s in range(S):
            kind = SurfaceKind(int(geometry.kind[s]))
            if kind is SurfaceKind.FLOOR:
                base[s], inv_pu[s], inv_pv[s] = tex.floor_color, 1 / tex.floor_tile_m, 1 / tex.floor_tile_m
                checker_amp[s], line_amp[s] = tex.floor_checker_amp, tex.grid_line_amp
            elif kind is SurfaceKind.CEILING:
                base[s], inv_pu[s], inv_pv[s] = tex.ceiling_color, 1 / tex.ceiling_tile_m, 1 / tex.ceiling_tile_m
                line_amp[s] = 0.5 * tex.grid_line_amp
            else:
                box = boxes[int(geometry.box_index[s])]
                axis = int(geometry.normal_axis[s])
                factor = shade.top if kind is SurfaceKind.TOP else (shade.x if axis == 0 else shade.y)
                base[s] = np.asarray(box.color) * factor
                if kind is SurfaceKind.SIDE:
                    inv_pu[s] = 1 / tex.wall_stripe_m
                    checker_amp[s], line_amp[s] = tex.wall_checker_amp, tex.grid_line_amp
                    band[s] = tex.wall_band_height_m
                elif kind is SurfaceKind.ROOM:
                    inv_pu[s], inv_pv[s] = 1 / tex.room_stripe_m, 1.0
                    checker_amp[s], line_amp[s] = 0.1, 0.6 * tex.grid_line_amp
        self.inv_period_u = inv_pu.astype(np.float32)
        self.inv_period_v = inv_pv.astype(np.float32)
        # Surfaces without the band get an unreachable centre.
        self.band_centre = np.where(np.isfinite(band[:, 0]), band.mean(axis=1), 1e9).astype(np.float32)
        self.band_half_height_m = np.float32(0.5 * (tex.wall_band_height_m[1] - tex.wall_band_height_m[0]))
        self.line_half_width_m = np.float32(tex.grid_line_m / 2)
        self.is_floor = (geometry.kind == SurfaceKind.FLOOR)
        # The colour of every (surface, parity, line, band, quadrant) combination.
        if S * _CODES_PER_SURFACE >= 2**15:
            raise ValueError(f"{S} surfaces are too many for the texture's int16 codes")
        lut = np.zeros((S, 2, 2, 2, 4, 3))
        for parity, line, in_band, quad in itertools.product(range(2), range(2), range(2), range(4)):
            rgb = base * ((1 - checker_amp * parity) * (1 - line_amp * line))[:, None]
            rgb = rgb + in_band * 0.5 * (1 - rgb)
            rgb = rgb + self.is_floor[:, None] * _FLOOR_QUADRANT_TINT[quad]
            lut[:, parity, line, in_band, quad] = rgb
        self.lut = (np.clip(lut, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(S * _CODES_PER_SURFACE, 3)
        # The same table packed one colour per uint32 (bytes R, G, B, 255): a 4-byte gather is
        # several times faster than a 3-byte row gather; OpenCV then drops the fourth byte.
        rgba = np.concatenate([self.lut, np.full((self.lut.shape[0], 1), 255, np.uint8)], axis=1)
        self.lut_rgba = np.ascontiguousarray(rgba).view(np.uint32).ravel()

    def codes(self, surface_id: np.ndarray, u_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
        """(N,) surface ids and in-plane (u, v), metres → (N,) int16 row of `lut`."""
        s = np.asarray(surface_id, dtype=np.intp)  # np.take with intp indices is the fastest gather
        u = np.asarray(u_m, dtype=np.float32)
        v = np.asarray(v_m, dtype=np.float32)
        half = np.float32(0.5)
        hw = self.line_half_width_m
        # In-place arithmetic throughout: fresh 720p temporaries cost page faults, not arithmetic.
        bits = []
        for coord, inv_period in ((u, self.inv_period_u), (v, self.inv_period_v)):
            f = np.take(inv_period, s)  # (N,) 1/m
            scaled = coord * f
            cell = np.floor(scaled)
            scaled -= cell  # fractional position in the period, [0, 1)
            scaled -= half
            np.abs(scaled, out=scaled)
            f *= -hw
            f += half
            bits.append((cell, scaled > f))  # on a grid line: within hw of a period boundary
        (cell_u, line), (cell_v, line_v) = bits
        line |= line_v
        cell_u += cell_v
        parity = cell_u.astype(np.int16)  # |u|, |v| < 3000 periods, so int16 is exact
        parity &= np.int16(1)
        band = v - np.take(self.band_centre, s)
        np.abs(band, out=band)
        in_band = band < self.band_half_height_m
        code = s.astype(np.int16)
        code <<= np.int16(5)
        parity <<= np.int16(4)
        code |= parity
        for flag, shift in ((line, 3), (in_band, 2), (v > 0, 1), (u > 0, 0)):
            flag16 = flag.view(np.uint8).astype(np.int16)
            flag16 <<= np.int16(shift)
            code |= flag16
        return code

    def rgb(self, surface_id: np.ndarray, u_m: np.ndarray, v_m: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(N,) int surface ids and (N,) in-plane coordinates (metres) → (N, 3) uint8 RGB (into `out`)."""
        rgba = np.take(self.lut_rgba, self.codes(surface_id, u_m, v_m).astype(np.intp))  # (N,) uint32
        # One long image row: OpenCV is fast along rows (an (N, 1, 4) column is ~50x slower).
        dst = None if out is None else out.reshape(1, -1, 3)
        return cv2.cvtColor(rgba.view(np.uint8).reshape(1, -1, 4), cv2.COLOR_RGBA2RGB, dst=dst).reshape(-1, 3)
