"""Colours for live points: sampled from the colour image, or from a colormap when there is none."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from rf.fusion.errors import FusionInputError


def check_colour(color: object, order: str, depth_width: int, depth_height: int) -> np.ndarray:
    """Validate a colour image registered to the depth image by scaling (same field of view)."""
    if not isinstance(color, np.ndarray):
        raise FusionInputError(f"color must be a numpy array, not {type(color).__name__}")
    if color.ndim != 3 or color.shape[2] not in (3, 4) or color.dtype != np.uint8:
        raise FusionInputError(f"color must be (h, w, 3) uint8, got shape {color.shape} dtype {color.dtype}")
    if order not in ("rgb", "bgr"):
        raise FusionInputError(f"color_order must be 'rgb' or 'bgr', not {order!r}")
    h, w = color.shape[:2]
    # Registration by scaling assumes the same field of view, hence the same aspect ratio.
    if abs(w * depth_height - h * depth_width) > 0.02 * w * depth_height:
        raise FusionInputError(
            f"color is {w}x{h}, depth {depth_width}x{depth_height}: different aspect ratios cannot be "
            "registered by scaling"
        )
    return color


@functools.lru_cache(maxsize=16)
def colour_index_map(depth_width: int, depth_height: int, color_width: int, color_height: int) -> np.ndarray:
    """(H·W,) int64 flat index of the colour pixel nearest each depth pixel's centre; cached."""
    # Pixel centres at integer coordinates: depth u ↦ colour (u + 0.5)·w/W − 0.5, then nearest.
    uc = np.clip(np.floor((np.arange(depth_width) + 0.5) * color_width / depth_width), 0, color_width - 1)
    vc = np.clip(np.floor((np.arange(depth_height) + 0.5) * color_height / depth_height), 0, color_height - 1)
    index = (vc.astype(np.int64)[:, None] * color_width + uc.astype(np.int64)[None, :]).reshape(-1)
    index.setflags(write=False)
    return index


def sample_colours(color: np.ndarray, order: str, pixel_index: np.ndarray, depth_width: int, depth_height: int) -> np.ndarray:
    """RGB (M, 3) uint8 colours of the depth pixels `pixel_index` (flat raster indices)."""
    h, w = color.shape[:2]
    flat = color.reshape(h * w, color.shape[2])  # (h·w, 3|4)
    if (w, h) != (depth_width, depth_height):
        pixel_index = colour_index_map(depth_width, depth_height, w, h)[pixel_index]
    rgb = np.take(flat, pixel_index, axis=0)  # (M, 3|4)
    if order == "bgr":
        return np.ascontiguousarray(rgb[:, 2::-1])
    return rgb if rgb.shape[1] == 3 else np.ascontiguousarray(rgb[:, :3])


def colormap_colours(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(M,) values → (M, 3) uint8 RGB on the Turbo colormap, `lo` blue … `hi` red (clamped)."""
    if values.shape[0] == 0:
        return np.empty((0, 3), dtype=np.uint8)
    t = (values.astype(np.float32) - np.float32(lo)) * np.float32(255.0 / (hi - lo))
    levels = np.clip(t, 0, 255).astype(np.uint8)  # (M,)
    bgr = cv2.applyColorMap(levels[:, None], cv2.COLORMAP_TURBO)  # (M, 1, 3) BGR
    return np.ascontiguousarray(bgr[:, 0, ::-1])
