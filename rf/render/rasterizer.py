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

import torch

from rf.render.projection import MIN_ALPHA, Projected

MAX_ALPHA = 0.99
MIN_TRANSMITTANCE = 1e-4


@dataclasses.dataclass(frozen=True)
class RasterSettings:
    """Tile size (pixels), splats per tile per round, and the chunk budget (floats per temporary)."""

    tile_size: int = 16
    chunk_gaussians: int = 32
    max_chunk_gaussians: int = 512
    max_chunk_elements: int = 1 << 21  # 8 MiB per float32 temporary of shape (B, K, P)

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
    tile = (y0[splat] + local // nx[splat]) * tiles_x + x0[splat] + local % nx[splat]  # (I,)

    depth_rank = torch.empty(m, dtype=torch.long, device=device)
    depth_rank[torch.argsort(proj.depth, stable=True)] = torch.arange(m, device=device)
    keys, order = torch.sort(tile * max(m, 1) + depth_rank[splat])  # the one global sort
    counts = torch.bincount(keys // max(m, 1), minlength=tiles_x * tiles_y)  # (tiles,)
    offsets = torch.zeros(tiles_x * tiles_y + 1, dtype=torch.long, device=device)
    offsets[1:] = torch.cumsum(counts, 0)
    return splat[order], offsets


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

    color_acc = torch.zeros(n_tiles, P, 3, device=device)
    depth_acc = torch.zeros(n_tiles, P, device=device)
    trans = torch.ones(n_tiles, P, device=device)  # transmittance left per pixel
    done = torch.zeros(n_tiles, P, dtype=torch.bool, device=device)

    if proj.count:
        splat_of_pair, offsets = bin_tiles(proj, tiles_x, tiles_y, ts)
        stats.intersections = int(splat_of_pair.shape[0])
        starts, ends = offsets[:-1], offsets[1:]
        pix = torch.arange(P, device=device)
        local_x = (pix % ts).float()  # (P,)
        local_y = (pix // ts).float()
        tile_ids = torch.arange(n_tiles, device=device)
        origin_x = ((tile_ids % tiles_x) * ts).float()  # (tiles,)
        origin_y = ((tile_ids // tiles_x) * ts).float()
        # Per-pair copies gathered once so each chunk does one index per attribute.
        mean2d = proj.mean2d[splat_of_pair]  # (I, 2)
        conic = proj.conic[splat_of_pair]  # (I, 3)
        opacity = proj.opacity[splat_of_pair]  # (I,)
        pair_rgbz = torch.cat([colors, proj.depth[:, None]], dim=1)[splat_of_pair]  # (I, 4)
        last_pair = stats.intersections - 1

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
                _composite_chunk(
                    tiles, starts[tiles] + k0, ends[tiles], k, last_pair,
                    mean2d, conic, opacity, pair_rgbz, origin_x, origin_y, local_x, local_y,
                    color_acc, depth_acc, trans, done,
                )  # fmt: skip
            k0 += k
            still = (ends[active] - starts[active] > k0) & ~done[active].all(dim=1)
            active = active[still]

    alpha = 1.0 - trans  # (tiles, P)
    rgb = color_acc + trans[..., None] * background  # (tiles, P, 3)
    depth = torch.where(alpha > 1e-6, depth_acc / alpha.clamp_min(1e-6), torch.full_like(alpha, float("inf")))
    return RasterOutput(
        rgb=_untile(rgb, tiles_x, tiles_y, ts, width, height),
        depth=_untile(depth, tiles_x, tiles_y, ts, width, height),
        alpha=_untile(alpha, tiles_x, tiles_y, ts, width, height),
        stats=stats,
    )


def _composite_chunk(
    tiles: torch.Tensor,  # (B,) tile ids
    first: torch.Tensor,  # (B,) first pair of this chunk per tile
    end: torch.Tensor,  # (B,) one past each tile's last pair
    k: int,
    last_pair: int,
    mean2d: torch.Tensor,  # (I, 2)
    conic: torch.Tensor,  # (I, 3)
    opacity: torch.Tensor,  # (I,)
    pair_rgbz: torch.Tensor,  # (I, 4) colour and depth
    origin_x: torch.Tensor,  # (tiles,)
    origin_y: torch.Tensor,
    local_x: torch.Tensor,  # (P,)
    local_y: torch.Tensor,
    color_acc: torch.Tensor,  # (tiles, P, 3), updated in place
    depth_acc: torch.Tensor,  # (tiles, P)
    trans: torch.Tensor,  # (tiles, P)
    done: torch.Tensor,  # (tiles, P) bool
) -> None:
    """Composite splats [first, first + k) of each tile in `tiles` behind what is already there."""
    idx = first[:, None] + torch.arange(k, device=first.device)  # (B, K)
    valid = idx < end[:, None]  # (B, K)
    idx = idx.clamp_max(last_pair)
    mx = mean2d[idx, 0] - origin_x[tiles, None]  # (B, K) centre in tile-local pixels
    my = mean2d[idx, 1] - origin_y[tiles, None]
    dx = local_x - mx[..., None]  # (B, K, P)
    dy = local_y - my[..., None]
    ca, cb, cc = (conic[idx, j, None] for j in range(3))  # each (B, K, 1)
    power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy  # (B, K, P)
    alpha = (opacity[idx, None] * torch.exp(power)).clamp_max(MAX_ALPHA)
    alpha = torch.where((alpha >= MIN_ALPHA) & valid[..., None], alpha, 0.0)

    t0 = trans[tiles]  # (B, P)
    t_after = t0[:, None, :] * torch.cumprod(1.0 - alpha, dim=1)  # (B, K, P) after each splat
    # T is non-increasing along K, so `ok` is a prefix: exactly the splats 3DGS would blend.
    ok = (t_after >= MIN_TRANSMITTANCE) & ~done[tiles][:, None, :]
    t_before = torch.cat([t0[:, None, :], t_after[:, :-1]], dim=1)  # (B, K, P)
    weight = torch.where(ok, alpha * t_before, 0.0)  # (B, K, P)
    rgbz = pair_rgbz[idx]  # (B, K, 4)
    contrib = weight.transpose(1, 2) @ rgbz  # (B, P, 4)
    color_acc[tiles] += contrib[..., :3]
    depth_acc[tiles] += contrib[..., 3]
    trans[tiles] = torch.where(ok, t_after, t0[:, None, :]).amin(dim=1)
    done[tiles] |= t_after[:, -1] < MIN_TRANSMITTANCE


def _untile(x: torch.Tensor, tiles_x: int, tiles_y: int, ts: int, width: int, height: int) -> torch.Tensor:
    """(tiles, P, ...) → (H, W, ...), cropping the partial tiles at the right and bottom edges."""
    rest = x.shape[2:]
    img = x.reshape(tiles_y, tiles_x, ts, ts, *rest).transpose(1, 2).reshape(tiles_y * ts, tiles_x * ts, *rest)
    return img[:height, :width]
