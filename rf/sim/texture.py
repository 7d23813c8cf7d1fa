"""The one procedural texture of the maze: (surface id, in-plane u, v in metres) → RGB.

Both the splat generator and the simulated camera colour points with `SurfaceTexture.rgb`, so the
Gaussians and the live points of one spot agree to the bit. The texture is a per-surface pattern
of a few binary features of each coordinate, evaluated at the centre of its 1 mm bin — checker
parity of ⌊c/P⌋, "on a grid line", the sign of c, and (along v) "inside the pale band" — combined
by a colour table per (surface, features): parity = parity_u xor parity_v, line = line_u or
line_v, floor quadrant = the two signs. The features of every bin are tabulated once per distinct
axis pattern, so per point the texture is two quantisations, two table reads and one colour read
(`texture_code`, compiled by numba and called per pixel by the camera's kernel too).

Floor: checker tiles with a dark grid, each quadrant tinted its own way (position reads from
colour). Maze walls/obstacles: their own hue, light/dark vertical stripes every `wall_stripe_m`
with tick lines and a pale band at camera height. Room walls: one hue per side, lines every
`room_stripe_m`, darker above 1 m. Ceiling: a grey grid. x faces, y faces and tops are shaded
differently so box edges read. Every surface can also carry a grain (`grain_amp`, off in the
shipped maze; the sim's stereo camera turns it on, `camera.stereo.grain_amp`): a brightness
factor per cell of a hashed value noise at two scales (`grain_cell_m` and four times it), the fine
detail real surfaces have and stereo matching needs — a flat tile gives a matcher nothing to
lock on, and the four-times cells keep texture where the fine ones shrink to a pixel or two
(beyond ~2 m at 640 × 360).
"""

from __future__ import annotations

import math

import numpy as np

from rf.sim.geometry import MazeGeometry, SurfaceKind
from rf.jit import jit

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
        self._grain_bins = float(tex.grain_cell_m / _BIN_M)
        self._grain_amp = float(tex.grain_amp)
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

    @property
    def bins_per_m(self) -> np.float32:
        return self._bins_per_m

    @property
    def bin_offset(self) -> np.float32:
        """Bin coordinate of 0 m: `bin = coord · bins_per_m + bin_offset` is ≥ 0 all over the room."""
        return np.float32(self._bin_offset)

    @property
    def tables(self) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.float32, np.float32, float, float]:
        """(table_u, table_v, n_bins, lut, bins_per_m, bin_offset, grain_bins, grain_amp): the
        texture's arguments of the compiled kernels (`_rgb_kernel`, `render_level`), in their order —
        the first three are those of `texture_code`, `lut` the colour table, the last two those of
        `grain_factor`. Numba takes no objects, so they travel loose.
        """
        return (self._table_u, self._table_v, self._n_bins, self.lut, self._bins_per_m, self.bin_offset,
                self._grain_bins, self._grain_amp)  # fmt: skip

    def rgb(self, surface_id: np.ndarray, u_m: np.ndarray, v_m: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(N,) int surface ids and (N,) in-plane coordinates (metres) → (N, 3) uint8 RGB (into `out`)."""
        surface = np.ascontiguousarray(surface_id, dtype=np.int64)  # (N,)
        u = np.ascontiguousarray(u_m, dtype=np.float32)
        v = np.ascontiguousarray(v_m, dtype=np.float32)
        if not surface.shape == u.shape == v.shape or surface.ndim != 1:
            raise ValueError(f"surface_id, u_m, v_m must be (N,) each, got {surface.shape}, {u.shape}, {v.shape}")
        if out is None:
            out = np.empty((surface.shape[0], 3), np.uint8)
        elif out.shape != (surface.shape[0], 3) or out.dtype != np.uint8:  # the kernel does not bounds-check
            raise ValueError(f"out must be ({surface.shape[0]}, 3) uint8, got {out.shape} {out.dtype}")
        _rgb_kernel(*self.tables, surface, u, v, out)
        return out


@jit
def texture_code(table_u: np.ndarray, table_v: np.ndarray, n_bins: int, surface: int, bin_u: float, bin_v: float) -> int:
    """Row of the colour table for one point: its surface and float32 bin coordinates (see `bin_offset`).

    The single definition of the per-point texture: the camera's kernel and `SurfaceTexture.rgb`
    (hence the splats) both call it. Truncation is floor since bins are ≥ 0 inside the room;
    outside it the index clamps to the tables' ends.
    """
    row = surface * n_bins
    last = table_u.shape[0] - 1
    iu = min(max(np.int64(bin_u) + row, 0), last)
    iv = min(max(np.int64(bin_v) + row, 0), last)
    return np.int64(table_u[iu]) | np.int64(table_v[iv])


@jit
def _cell_noise(salt: int, cell_u: int, cell_v: int) -> float:
    """A value in [0, 1) hashed from integer cell coordinates (a 32-bit integer mix)."""
    h = (cell_u * 73856093) ^ (cell_v * 19349663) ^ (salt * 83492791)
    h &= 0xFFFFFFFF
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
    h ^= h >> 12
    h = (h * 0x297A2D39) & 0xFFFFFFFF
    h ^= h >> 15
    return (h & 0xFFFF) / 65536.0


@jit
def grain_factor(surface: int, bin_u: float, bin_v: float, grain_bins: float, grain_amp: float) -> float:
    """Brightness factor in [1 − amp, 1 + amp) of one point: fine plus 4×-coarser cells of value noise.

    Cells are counted in texture bins (float32 bin coordinates as `texture_code` takes them).
    """
    if grain_amp == 0.0:
        return 1.0
    fine = _cell_noise(2 * surface, np.int64(bin_u / grain_bins), np.int64(bin_v / grain_bins))
    coarse = _cell_noise(2 * surface + 1, np.int64(bin_u / (4.0 * grain_bins)), np.int64(bin_v / (4.0 * grain_bins)))
    return 1.0 + grain_amp * (fine + coarse - 1.0)


@jit
def grained(channel: int, factor: float) -> int:
    """One uint8 colour channel scaled by a grain factor, rounded and clipped."""
    return min(255, np.int64(channel * factor + 0.5))


@jit
def _rgb_kernel(
    table_u: np.ndarray,
    table_v: np.ndarray,
    n_bins: int,
    lut: np.ndarray,
    bins_per_m: np.float32,
    bin_offset: np.float32,
    grain_bins: float,
    grain_amp: float,
    surface: np.ndarray,
    u_m: np.ndarray,
    v_m: np.ndarray,
    out: np.ndarray,
) -> None:
    """(N,) surfaces and float32 (u, v) metres → (N, 3) uint8 RGB written into `out`."""
    for i in range(surface.shape[0]):
        bin_u, bin_v = u_m[i] * bins_per_m + bin_offset, v_m[i] * bins_per_m + bin_offset
        code = texture_code(table_u, table_v, n_bins, surface[i], bin_u, bin_v)
        f = grain_factor(surface[i], bin_u, bin_v, grain_bins, grain_amp)
        out[i, 0] = grained(lut[code, 0], f)
        out[i, 1] = grained(lut[code, 1], f)
        out[i, 2] = grained(lut[code, 2], f)
