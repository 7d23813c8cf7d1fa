"""Depth-tested point sprites: live-cloud points and the twin's surface samples as pixel discs.

Every point becomes a filled disc of its own pixel radius; a z-buffer keeps the nearest point per
pixel (ties broken by input order, so the result is deterministic), and the sprite is drawn only
where it is nearer than what the image already holds (the splats' expected depth).
"""

from __future__ import annotations

import numpy as np
import torch

from rf.render.cameras import RenderCamera
from rf.render.errors import RenderError

MAX_SPRITE_RADIUS_PX = 24


def _disc_offsets(radius_px: int, device: torch.device) -> torch.Tensor:
    """(S, 2) int64 (dx, dy) offsets of a filled disc; radius 0 is the single centre pixel."""
    r = torch.arange(-radius_px, radius_px + 1, device=device)
    dy, dx = torch.meshgrid(r, r, indexing="ij")
    inside = dx * dx + dy * dy <= radius_px * radius_px + radius_px  # +r: rounder small discs
    return torch.stack([dx[inside], dy[inside]], dim=-1)


def draw_points(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    camera: RenderCamera,
    points_world: np.ndarray,
    colors: np.ndarray,
    radius_px: np.ndarray | int,
    near_m: float = 0.05,
) -> None:
    """Draw points into `rgb` (H, W, 3) float32 [0, 1] and `depth` (H, W) metres, in place.

    points_world: (N, 3) float, world metres. colors: (N, 3) uint8 or float in [0, 1].
    radius_px:    disc radius in pixels, one int for all or (N,) ints (clamped to 0..24).
    """
    pts = np.asarray(points_world)
    cols = np.asarray(colors)
    if pts.ndim != 2 or pts.shape[1] != 3 or cols.shape != pts.shape:
        raise RenderError(f"points must be (N, 3) with (N, 3) colours, got {pts.shape} and {cols.shape}")
    if pts.shape[0] == 0:
        return
    device = rgb.device
    height, width = depth.shape
    cols_f = cols.astype(np.float32) / 255.0 if cols.dtype == np.uint8 else cols.astype(np.float32)
    radii = np.broadcast_to(np.asarray(radius_px, dtype=np.int64), (pts.shape[0],))
    T_cw = camera.T_camera_world.as_matrix()
    p_cam = pts.astype(np.float64) @ T_cw[:3, :3].T + T_cw[:3, 3]  # (N, 3)
    z = p_cam[:, 2]
    keep = np.isfinite(p_cam).all(axis=1) & (z > near_m)
    k = camera.intrinsics
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(k.fx * p_cam[:, 0] / z + k.cx)
        v = np.rint(k.fy * p_cam[:, 1] / z + k.cy)
    r = np.clip(radii, 0, MAX_SPRITE_RADIUS_PX)
    keep &= (u + r >= 0) & (u - r <= width - 1) & (v + r >= 0) & (v - r <= height - 1)
    if not keep.any():
        return
    uv = torch.as_tensor(np.stack([u[keep], v[keep]], axis=1).astype(np.int64), device=device)  # (M, 2)
    zt = torch.as_tensor(z[keep], dtype=torch.float32, device=device)  # (M,)
    ct = torch.as_tensor(cols_f[keep], device=device)  # (M, 3)
    rt = r[keep]

    pix_all, z_all, src_all = [], [], []
    for radius in np.unique(rt):
        sel = torch.as_tensor(np.nonzero(rt == radius)[0], device=device)  # points of this radius
        px = uv[sel, None, :] + _disc_offsets(int(radius), device)[None]  # (m, S, 2)
        inside = (px[..., 0] >= 0) & (px[..., 0] < width) & (px[..., 1] >= 0) & (px[..., 1] < height)
        flat = (px[..., 1] * width + px[..., 0])[inside]  # (pixels,)
        pix_all.append(flat)
        z_all.append(zt[sel, None].expand(inside.shape)[inside])
        src_all.append(sel[:, None].expand(inside.shape)[inside])
    pix, zs, src = torch.cat(pix_all), torch.cat(z_all), torch.cat(src_all)

    # Z-buffer: the nearest fragment per pixel (scatter-min of depth), ties to the lowest source
    # index (scatter-min of the winners' sources) — order-independent, hence deterministic.
    n_pix = height * width
    z_min = torch.full((n_pix,), float("inf"), device=device).scatter_reduce_(0, pix, zs, "amin")
    win = zs == z_min[pix]
    first_src = torch.full((n_pix,), len(rt), dtype=torch.long, device=device)
    first_src.scatter_reduce_(0, pix[win], src[win], "amin")
    pix = torch.nonzero(first_src < len(rt)).squeeze(1)
    zs, src = z_min[pix], first_src[pix]

    flat_depth = depth.view(-1)
    nearer = zs < flat_depth[pix]
    pix, zs, src = pix[nearer], zs[nearer], src[nearer]
    rgb.view(-1, 3)[pix] = ct[src]
    flat_depth[pix] = zs
