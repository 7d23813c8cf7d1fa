"""Tile rasteriser: depth-sorted front-to-back alpha compositing of projected splats.

Memory stays bounded by the tile scheme, never by pixels × Gaussians:
  1. binning — each splat's footprint (centre ± radius) covers a rectangle of 16×16 tiles; every
     (tile, splat) pair gets an int64 key tile_id · M + depth_rank, and ONE global sort puts the
     pairs of each tile contiguous and front-to-back (unique keys, so the order is deterministic);
  2. compositing — rounds over the sorted lists: each round takes the next K splats of every
     still-active tile, in batches of B tiles with B·K·P ≤ `max_chunk_elements` (P = pixels per
     tile), evaluates alpha = min(0.99, o·exp(-½ dᵀ Σ2D⁻¹ d)) (skipped below 1/255), and composites
     with a cumulative product of (1 - alpha) carried from round to round. A pixel stops, as in
     3DGS, at the first splat that would take its transmittance below 1e-4 (that splat is not
     added); a tile leaves the active set once all its pixels have stopped or its list is done.
The working set is the intersection arrays (O(pairs)) plus one chunk of B·K·P floats.

The depth image is the expected depth Σ wᵢ zᵢ / Σ wᵢ of the composited splats (z = camera-space
depth of each splat's centre, metres), with wᵢ = αᵢ Tᵢ; `inf` where nothing was drawn
(Σ wᵢ < 1e-6). Divide-by-alpha makes it the depth of "the surface" even where the splats
are not fully opaque, which is what depth-testing overlays against the scene needs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
import torch.nn.functional as F

from rf.render.projection import MIN_ALPHA, Projected

MAX_ALPHA = 0.99
MIN_TRANSMITTANCE = 1e-4
# F.threshold keeps x > t; these float32 neighbours below make it keep x ≥ the 3DGS limits.
_BELOW_MIN_ALPHA = float(np.nextafter(np.float32(MIN_ALPHA), np.float32(0)))
LOG_ALPHA_FLOOR = -20.0  # exp(-20) ≈ 2e-9: far below 1/255, still a normal float32
_BELOW_MIN_TRANSMITTANCE = float(np.nextafter(np.float32(MIN_TRANSMITTANCE), np.float32(0)))


@dataclasses.dataclass(frozen=True)
class RasterSettings:
    """Tile size (pixels), splats per tile per round, and the chunk budget (floats per temporary)."""

    tile_size: int = 16
    chunk_gaussians: int = 16
    max_chunk_gaussians: int = 512
    max_chunk_elements: int = 1 << 19  # 2 MiB per float32 temporary of shape (B, K, P): cache-sized

    def __post_init__(self) -> None:
        if self.tile_size < 1 or self.chunk_gaussians < 1 or self.max_chunk_gaussians < self.chunk_gaussians:
            raise ValueError(f"bad raster settings {self}")
        if self.max_chunk_elements < self.tile_size**2 * self.chunk_gaussians:
            raise ValueError("max_chunk_elements must hold at least one tile × chunk_gaussians")


@dataclasses.dataclass
class RasterStats:
    """What one frame cost: visible splats, (tile, splat) pairs, rounds, largest (B, K, P) chunk."""

    visible: int = 0
    intersections: int = 0
    rounds: int = 0
    batches: int = 0
    peak_chunk_elements: int = 0


@dataclasses.dataclass
class RasterOutput:
    """rgb (H, W, 3) float32 over the background; depth (H, W) float32 metres; alpha (H, W)."""

    rgb: torch.Tensor
    depth: torch.Tensor
    alpha: torch.Tensor
    stats: RasterStats


def bin_tiles(proj: Projected, tiles_x: int, tiles_y: int, tile_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(splat index per pair, sorted by tile then depth) (I,) int64 and tile offsets (tiles + 1,)."""
    device = proj.mean2d.device
    m = proj.count
    u, v, r = proj.mean2d[:, 0], proj.mean2d[:, 1], proj.radius
    x0 = torch.floor((u - r) / tile_size).clamp(0, tiles_x - 1).long()  # (M,)
    x1 = torch.floor((u + r) / tile_size).clamp(0, tiles_x - 1).long()
    y0 = torch.floor((v - r) / tile_size).clamp(0, tiles_y - 1).long()
    y1 = torch.floor((v + r) / tile_size).clamp(0, tiles_y - 1).long()
    nx = x1 - x0 + 1
    n_tiles = nx * (y1 - y0 + 1)  # (M,) tiles each splat touches
    splat = torch.repeat_interleave(torch.arange(m, device=device), n_tiles)  # (I,)
    first = torch.cumsum(n_tiles, 0) - n_tiles  # (M,) first pair of each splat
    local = torch.arange(splat.shape[0], device=device) - first[splat]  # (I,) index in its rectangle
    tx = x0[splat] + local % nx[splat]  # (I,)
    ty = y0[splat] + local // nx[splat]
    reach = _reaches_tile(proj, splat, tx, ty, tile_size)
    splat, tile = splat[reach], (ty * tiles_x + tx)[reach]

    depth_rank = torch.empty(m, dtype=torch.long, device=device)
    depth_rank[torch.argsort(proj.depth, stable=True)] = torch.arange(m, device=device)
    keys, order = torch.sort(tile * max(m, 1) + depth_rank[splat])  # the one global sort
    counts = torch.bincount(keys // max(m, 1), minlength=tiles_x * tiles_y)  # (tiles,)
    offsets = torch.zeros(tiles_x * tiles_y + 1, dtype=torch.long, device=device)
    offsets[1:] = torch.cumsum(counts, 0)
    return splat[order], offsets


def _reaches_tile(proj: Projected, splat: torch.Tensor, tx: torch.Tensor, ty: torch.Tensor, ts: int) -> torch.Tensor:
    """(I,) bool: does splat `splat` reach alpha ≥ 1/255 at some pixel of tile (tx, ty)?

    The bounding square of the radius also covers tiles that only the corners of the square
    touch; this test minimises the quadratic form q = dᵀ C d over the tile's pixel rectangle
    exactly (zero if the centre is inside, else the smallest of the four edge minima, each a 1D
    quadratic clamped to the edge) and keeps the pair when o · exp(-q/2) ≥ 1/255.
    """
    a, b, c = proj.conic[splat].unbind(-1)  # (I,) each
    lo_x = tx.float() * ts - proj.mean2d[splat, 0]  # (I,) tile rectangle relative to the centre
    hi_x = lo_x + (ts - 1)
    lo_y = ty.float() * ts - proj.mean2d[splat, 1]
    hi_y = lo_y + (ts - 1)

    def q(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
        return a * dx * dx + 2 * b * dx * dy + c * dy * dy

    inside = (lo_x <= 0) & (hi_x >= 0) & (lo_y <= 0) & (hi_y >= 0)
    q_min = torch.where(inside, 0.0, float("inf"))
    for dx in (lo_x, hi_x):  # vertical edges: best dy = -b dx / c, clamped to the edge
        q_min = torch.minimum(q_min, q(dx, torch.clamp(-b * dx / c, lo_y, hi_y)))
    for dy in (lo_y, hi_y):  # horizontal edges
        q_min = torch.minimum(q_min, q(torch.clamp(-b * dy / a, lo_x, hi_x), dy))
    return torch.log(proj.opacity[splat]) - 0.5 * q_min >= math.log(MIN_ALPHA)


def rasterize(
    proj: Projected,
    colors: torch.Tensor,
    width: int,
    height: int,
    background: torch.Tensor,
    settings: RasterSettings = RasterSettings(),
) -> RasterOutput:
    """Composite the projected splats (colours (M, 3)) over `background` (3,) into an H×W image."""
    device = colors.device
    ts = settings.tile_size
    tiles_x, tiles_y = -(-width // ts), -(-height // ts)
    n_tiles, P = tiles_x * tiles_y, ts * ts
    stats = RasterStats(visible=proj.count)

    acc = torch.zeros(n_tiles, P, 5, device=device)  # Σ w·(r, g, b, z, 1) per pixel
    trans = torch.ones(n_tiles, P, device=device)  # live transmittance, 0 once a pixel stopped
    trans_final = torch.zeros(n_tiles, P, device=device)  # transmittance where a pixel stopped

    if proj.count:
        splat_of_pair, offsets = bin_tiles(proj, tiles_x, tiles_y, ts)
        stats.intersections = int(splat_of_pair.shape[0])
        starts, ends = offsets[:-1], offsets[1:]
        tile_of_pair = torch.repeat_interleave(torch.arange(n_tiles, device=device), ends - starts)  # (I,)
        coef = _pair_coefficients(proj, splat_of_pair, tile_of_pair, tiles_x, ts)  # (I + 1, 6)
        pair_rgbz1 = torch.cat(
            [colors, proj.depth[:, None], torch.ones_like(proj.depth[:, None])], dim=1
        )[splat_of_pair]  # (I, 5)
        pair_rgbz1 = torch.cat([pair_rgbz1, torch.zeros(1, 5, device=device)])  # + padding pair
        pad = stats.intersections  # index of the padding pair (alpha 0)
        pix = torch.arange(P, device=device)
        px, py = (pix % ts).float() - 0.5 * (ts - 1), (pix // ts).float() - 0.5 * (ts - 1)
        mono = torch.stack([px * px, px * py, py * py, px, py, torch.ones_like(px)])  # (6, P)

        active = torch.nonzero(ends > starts).squeeze(1)
        k0 = 0
        while active.numel():
            # Fewer active tiles → longer chunks: fewer rounds for the deep tiles at the same memory.
            k = max(settings.chunk_gaussians, min(settings.max_chunk_gaussians, settings.max_chunk_elements // (active.numel() * P)))
            batch = max(1, settings.max_chunk_elements // (k * P))
            stats.rounds += 1
            for tiles in active.split(batch):
                stats.batches += 1
                stats.peak_chunk_elements = max(stats.peak_chunk_elements, tiles.numel() * k * P)
                idx = starts[tiles, None] + k0 + torch.arange(k, device=device)  # (B, K)
                idx = torch.where(idx < ends[tiles, None], idx, pad)
                _composite_chunk(tiles, idx, coef, pair_rgbz1, mono, acc, trans, trans_final)
            k0 += k
            still = (ends[active] - starts[active] > k0) & (trans[active] > 0).any(dim=1)
            active = active[still]

    t_end = trans + trans_final  # (tiles, P): one of the two is zero
    alpha = 1.0 - t_end
    rgb = acc[..., :3] + t_end[..., None] * background  # (tiles, P, 3)
    weight = acc[..., 4]
    depth = torch.where(weight > 1e-6, acc[..., 3] / weight.clamp_min(1e-6), torch.full_like(weight, float("inf")))
    return RasterOutput(
        rgb=_untile(rgb, tiles_x, tiles_y, ts, width, height),
        depth=_untile(depth, tiles_x, tiles_y, ts, width, height),
        alpha=_untile(alpha, tiles_x, tiles_y, ts, width, height),
        stats=stats,
    )


def _pair_coefficients(
    proj: Projected, splat_of_pair: torch.Tensor, tile_of_pair: torch.Tensor, tiles_x: int, ts: int
) -> torch.Tensor:
    """(I + 1, 6) coefficients of log alpha as a quadratic in tile-centred pixel coordinates.

    log(o · exp(-½ dᵀ C d)) with d = p - μ expands to A px² + B px py + C py² + D px + E py + F,
    so every chunk's (B, K, P) exponent is one batched matmul with the (6, P) monomials instead of
    a dozen elementwise passes. Coordinates are relative to each tile's centre to keep the
    expansion well conditioned. The extra last row (F = -inf) is the padding pair: alpha 0.
    """
    a, b, c = proj.conic[splat_of_pair].unbind(-1)  # each (I,)
    centre_x = (tile_of_pair % tiles_x).float() * ts + 0.5 * (ts - 1)
    centre_y = (tile_of_pair // tiles_x).float() * ts + 0.5 * (ts - 1)
    mx = proj.mean2d[splat_of_pair, 0] - centre_x
    my = proj.mean2d[splat_of_pair, 1] - centre_y
    log_o = torch.log(proj.opacity[splat_of_pair])
    coef = torch.stack(
        [-0.5 * a, -b, -0.5 * c, a * mx + b * my, c * my + b * mx, log_o - 0.5 * (a * mx * mx + 2 * b * mx * my + c * my * my)],
        dim=-1,
    )
    pad = torch.zeros(1, 6, device=coef.device)
    pad[0, 5] = float("-inf")
    return torch.cat([coef, pad])


def _composite_chunk(
    tiles: torch.Tensor,  # (B,) tile ids
    idx: torch.Tensor,  # (B, K) pair index per tile, front to back (padding pair past the end)
    coef: torch.Tensor,  # (I + 1, 6)
    pair_rgbz1: torch.Tensor,  # (I + 1, 5) colour, depth, 1
    mono: torch.Tensor,  # (6, P)
    acc: torch.Tensor,  # (tiles, P, 5), updated in place
    trans: torch.Tensor,  # (tiles, P), updated in place
    trans_final: torch.Tensor,  # (tiles, P), updated in place
) -> None:
    """Composite the K splats `idx` of each tile in `tiles` behind what is already there."""
    # Clamp the exponent first: exp of the very negative exponents of distant pixels (and of the
    # padding's -inf) underflows to denormals or zero, which the CPU computes ~50× slower.
    alpha = torch.matmul(coef[idx], mono).clamp_(LOG_ALPHA_FLOOR, 0.0).exp_().clamp_max_(MAX_ALPHA)  # (B, K, P)
    alpha = F.threshold(alpha, _BELOW_MIN_ALPHA, 0.0)  # skip alpha < 1/255
    one_minus = 1.0 - alpha
    t0 = trans.index_select(0, tiles)  # (B, P)
    t_after = torch.cumprod(one_minus, dim=1).mul_(t0[:, None, :])  # (B, K, P) T after each splat
    # T is non-increasing along K, so T_after ≥ 1e-4 holds on a prefix: exactly the splats 3DGS
    # blends before it stops. Zeroing T_after past that point zeroes their weights, since
    # w_k = α_k T_k = T_after_k · α_k / (1 - α_k). A stopped pixel has t0 = 0: no weight at all.
    t_after = F.threshold(t_after, _BELOW_MIN_TRANSMITTANCE, 0.0)
    weight = alpha.div_(one_minus).mul_(t_after)  # (B, K, P), reuses alpha's storage
    contrib = torch.bmm(weight.transpose(1, 2), pair_rgbz1[idx])  # (B, P, 5)
    acc.index_add_(0, tiles, contrib)
    t_new = t0 - contrib[..., 4]  # telescoped: T after the last blended splat
    stopped = t_after[:, -1] == 0.0  # (B, P); includes pixels stopped earlier (t0 = 0)
    trans_final.index_add_(0, tiles, torch.where(stopped, t_new, 0.0))  # t_new = 0 for the earlier
    trans.index_copy_(0, tiles, torch.where(stopped, 0.0, t_new))


def _untile(x: torch.Tensor, tiles_x: int, tiles_y: int, ts: int, width: int, height: int) -> torch.Tensor:
    """(tiles, P, ...) → (H, W, ...), cropping the partial tiles at the right and bottom edges."""
    rest = x.shape[2:]
    img = x.reshape(tiles_y, tiles_x, ts, ts, *rest).transpose(1, 2).reshape(tiles_y * ts, tiles_x * ts, *rest)
    return img[:height, :width]
