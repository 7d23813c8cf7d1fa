"""Depth image decoding: which pixels carry a reading within the range limits, and their z in metres.

u16 depth (millimetres, TUM's 1/5000 m, …) is masked in its own integer units — integer compares,
no float conversion of the whole image; float depth is metres times `depth_scale_m` (normally 1).
0, NaN and ±inf mean "no reading".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rf.fusion.errors import FusionInputError


@dataclasses.dataclass(frozen=True)
class DepthMask:
    """The pixels of a depth image kept for back-projection."""

    keep: np.ndarray  # (H, W) bool: a reading with min_m <= z <= max_m
    kept: int  # number of True pixels in `keep`
    invalid: int  # pixels with no reading
    out_of_range: int  # pixels with a reading outside [min_m, max_m]


def check_depth(depth: object, scale_m: object, width: int, height: int) -> np.ndarray:
    """Validate a depth image against its camera; returns it as an ndarray (never copies)."""
    if not isinstance(depth, np.ndarray):
        raise FusionInputError(f"depth must be a numpy array, not {type(depth).__name__}")
    if depth.ndim != 2:
        raise FusionInputError(f"depth must be a 2-D image, got shape {depth.shape}")
    if depth.shape != (height, width):
        raise FusionInputError(f"depth is {depth.shape[1]}x{depth.shape[0]} but the camera is {width}x{height}")
    if depth.dtype not in (np.uint16, np.float32, np.float64):
        raise FusionInputError(f"depth must be uint16 or float32 (metres), not {depth.dtype}")
    if not (isinstance(scale_m, (int, float)) and math.isfinite(scale_m) and scale_m > 0):
        raise FusionInputError(f"depth_scale_m must be a positive number, not {scale_m!r}")
    return depth


def depth_mask(depth: np.ndarray, scale_m: float, min_m: float, max_m: float) -> DepthMask:
    """Pixels with a reading whose z lies in [min_m, max_m] (depth already checked)."""
    if depth.dtype == np.uint16:
        # Range limits in depth units; a reading of 0 is "none", so the lower bound is at least 1.
        lo = max(1, math.ceil(min_m / scale_m - 1e-9))
        hi = min(65535, math.floor(max_m / scale_m + 1e-9))
        if lo > hi:
            keep = np.zeros(depth.shape, dtype=bool)
        else:  # lo <= d <= hi as one wrapping subtract and one compare
            keep = np.subtract(depth, np.uint16(lo), dtype=np.uint16) <= np.uint16(hi - lo)
        readings = depth.size - int(np.count_nonzero(depth == 0))
    else:
        d = depth if scale_m == 1.0 else depth * scale_m
        keep = (d >= min_m) & (d <= max_m)  # NaN compares False
        readings = int(np.count_nonzero((d > 0) & (d < np.inf)))
    kept = int(np.count_nonzero(keep))
    return DepthMask(keep, kept, depth.size - readings, readings - kept)


def depth_m_at(depth: np.ndarray, scale_m: float, pixel_index: np.ndarray) -> np.ndarray:
    """(M,) float32 depth in metres of the pixels `pixel_index` (flat raster indices)."""
    z = depth.reshape(-1)[pixel_index].astype(np.float32)
    if scale_m != 1.0:
        z *= np.float32(scale_m)
    return z
