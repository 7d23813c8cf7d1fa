"""The one procedural texture of the maze: (surface id, in-plane u, v in metres) → RGB.

Both the splat generator and the simulated camera colour points with `SurfaceTexture.rgb`, so the
Gaussians and the live points of one spot agree to the bit. The texture is a per-surface pattern
of a few binary features of each coordinate, evaluated at the centre of its 1 mm bin — checker
parity of ⌊c/P⌋, "on a grid line", the sign of c, and (along v) "inside the pale band" — combined
by a colour table per (surface, features): parity = parity_u xor parity_v, line = line_u or
line_v, floor quadrant = the two signs. The features of every bin are tabulated once per distinct
axis pattern, so per pixel the texture is two quantisations, three small gathers and one colour
gather — what keeps a 720p colour image within the camera's frame budget.

Floor: checker tiles with a dark grid, each quadrant tinted its own way (position reads from
colour). Maze walls/obstacles: their own hue, light/dark vertical stripes every `wall_stripe_m`
with tick lines and a pale band at camera height. Room walls: one hue per side, lines every
`room_stripe_m`, darker above 1 m. Ceiling: a grey grid. x faces, y faces and tops are shaded
differently so box edges read.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from rf.sim.geometry import MazeGeometry, SurfaceKind

_OFF = 1e-9  # inverse period of a feature that never changes across the room
_BIN_M = 0.001  # features are evaluated at the centre of 1 mm bins

# Per-quadrant floor tint (added RGB), quadrant index = (x > 0) + 2 (y > 0).
_FLOOR_QUADRANT_TINT = np.array([[-0.06, -0.02, 0.08], [0.08, -0.02, -0.04], [-0.04, 0.06, 0.02], [0.08, 0.05, -0.06]])
# Feature bits of a code: u's parity, line, sign; v's parity, line, sign, band.
_PU, _LU, _SU, _PV, _LV, _SV, _BAND = (1 << k for k in range(7))
_CODES_PER_SURFACE = 128


def _axis_features(
    coord_m: np.ndarray, inv_period: float, half_line_m: float, band: tuple[float, float] | None, shift: int
) -> np.ndarray:
    """Feature bits (parity, line, sign[, band]) of coordinates, shifted into place; (N,) int32."""
    scaled = coord_m * inv_period
    cell = np.floor(scaled)
    parity = cell.astype(np.int64) & 1
    line = np.abs(scaled - cell - 0.5) > 0.5 - half_line_m * inv_period
    bits = parity | (line.astype(np.int64) << 1) | ((coord_m > 0).astype(np.int64) << 2)
    if band is not None:
        bits |= ((coord_m >= band[0]) & (coord_m < band[1])).astype(np.int64) << 3
    return (bits << shift).astype(np.int32)


class SurfaceTexture:
    """Texture parameters of every surface of one maze; `rgb` evaluates the texture."""

    def __init__(self, geometry: MazeGeometry) -> None:
        tex = geometry.maze.texture
        shade = tex.face_shade
        S = geometry.surface_count
        if S * _CODES_PER_SURFACE > np.iinfo(np.int16).max:
            raise ValueError(f"{S} surfaces are too many for the texture's int16 codes")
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
        half_line = tex.grid_line_m / 2
        self.is_floor = geometry.kind == SurfaceKind.FLOOR
        # Tabulate the features of every 1 mm bin for each distinct axis pattern.
        extent = max(geometry.room_half_xy.max(), geometry.room_height_m) + 0.05
        self._bin_offset = int(math.ceil(extent / _BIN_M))  # bin of coordinate 0
        n_bins = 2 * self._bin_offset + 1
        centres = (np.arange(n_bins) - self._bin_offset + 0.5) * _BIN_M  # (n_bins,)
        patterns: dict = {}
        table_u = np.empty((S, n_bins), np.int16)  # per surface: its code base | u features of each bin
        table_v = np.empty((S, n_bins), np.int16)  # per surface: v features of each bin
        for s in range(S):
            key_u = ("u", float(inv_pu[s]), None)
            key_v = ("v", float(inv_pv[s]), tuple(band[s]) if np.isfinite(band[s, 0]) else None)
            for key, shift in ((key_u, 0), (key_v, 3)):
                if key not in patterns:
                    patterns[key] = _axis_features(centres, key[1], half_line, key[2], shift)
            table_u[s] = patterns[key_u] | (s * _CODES_PER_SURFACE)
            table_v[s] = patterns[key_v]
        self._table_u = table_u.ravel()
        self._table_v = table_v.ravel()
        self._n_bins = n_bins
        self._bins_per_m = np.float32(1 / _BIN_M)
        # The colour of every (surface, features) combination.
        code = np.arange(_CODES_PER_SURFACE)
        parity = ((code & _PU) > 0) ^ ((code & _PV) > 0)
        line = ((code & _LU) > 0) | ((code & _LV) > 0)
        in_band = (code & _BAND) > 0
        quad = ((code & _SU) > 0).astype(int) + 2 * ((code & _SV) > 0)
        rgb = base[:, None, :] * ((1 - checker_amp[:, None] * parity) * (1 - line_amp[:, None] * line))[..., None]
        rgb = rgb + in_band[None, :, None] * 0.5 * (1 - rgb)  # (S, 128, 3)
        rgb = rgb + self.is_floor[:, None, None] * _FLOOR_QUADRANT_TINT[quad][None]
        self.lut = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(S * _CODES_PER_SURFACE, 3)
        # The same table packed one colour per uint32 (bytes R, G, B, 255): a 4-byte gather is
        # several times faster than a 3-byte row gather; OpenCV then drops the fourth byte.
        rgba = np.concatenate([self.lut, np.full((self.lut.shape[0], 1), 255, np.uint8)], axis=1)
        self.lut_rgba = np.ascontiguousarray(rgba).view(np.uint32).ravel()

    @property
    def bins_per_m(self) -> np.float32:
        return self._bins_per_m

    @property
    def bin_offset(self) -> int:
        """Bin coordinate of 0 m: `bin = coord · bins_per_m + bin_offset` is ≥ 0 all over the room."""
        return self._bin_offset

    def codes_from_bins(self, surface_id: np.ndarray, bin_u: np.ndarray, bin_v: np.ndarray) -> np.ndarray:
        """(N,) surface ids and bin coordinates (see `bin_offset`) → (N,) intp row of `lut`."""
        row = np.asarray(surface_id, dtype=np.int32) * np.int32(self._n_bins)  # (N,) the surface's table row
        code = None
        for bins, table in ((bin_u, self._table_u), (bin_v, self._table_v)):
            index = np.asarray(bins).astype(np.int32)  # truncation is floor: bins are ≥ 0
            index += row
            features = np.take(table, index, mode="clip")  # (N,) int16
            code = features if code is None else code | features
        return code.astype(np.intp)

    def codes(self, surface_id: np.ndarray, u_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
        """(N,) surface ids and in-plane (u, v), metres → (N,) intp row of `lut`."""
        scale, offset = self._bins_per_m, np.float32(self._bin_offset)
        u = np.asarray(u_m, dtype=np.float32) * scale + offset
        v = np.asarray(v_m, dtype=np.float32) * scale + offset
        return self.codes_from_bins(surface_id, u, v)

    def rgb_from_codes(self, codes: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(N,) codes → (N, 3) uint8 RGB (into `out`)."""
        rgba = np.take(self.lut_rgba, codes)  # (N,) uint32
        # One long image row: OpenCV is fast along rows (an (N, 1, 4) column is ~50x slower).
        dst = None if out is None else out.reshape(1, -1, 3)
        return cv2.cvtColor(rgba.view(np.uint8).reshape(1, -1, 4), cv2.COLOR_RGBA2RGB, dst=dst).reshape(-1, 3)

    def rgb(self, surface_id: np.ndarray, u_m: np.ndarray, v_m: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(N,) int surface ids and (N,) in-plane coordinates (metres) → (N, 3) uint8 RGB (into `out`)."""
        return self.rgb_from_codes(self.codes(surface_id, u_m, v_m), out)
