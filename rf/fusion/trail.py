"""A fading trail: the last K fused frames kept in world space and drawn behind the newest."""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

_GREY = np.float32(128.0)


@dataclasses.dataclass(frozen=True)
class FusedFrame:
    """One frame's world points after filtering (before the point budget of the composition)."""

    points_world: np.ndarray  # (N, 3) float32
    colors: np.ndarray  # (N, 3) uint8 RGB
    stamp_s: float


def stride_subsample(n: int, keep: int) -> np.ndarray:
    """Deterministic, evenly spread (keep,) int64 indices out of range(n) (all of them if keep ≥ n)."""
    if keep >= n:
        return np.arange(n, dtype=np.int64)
    if keep <= 0:
        return np.empty(0, dtype=np.int64)
    return (np.arange(keep, dtype=np.int64) * n) // keep


class Trail:
    """Keeps the `frames` most recent fused frames (not thread-safe: the pipeline holds a lock)."""

    def __init__(self, frames: int, fade: float) -> None:
        self.frames = frames
        self.fade = fade
        self._history: collections.deque[FusedFrame] = collections.deque(maxlen=frames)

    def compose(self, newest: FusedFrame, max_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Newest frame first, then older ones faded, within `max_points`; remembers `newest`.

        Returns (points (N, 3) float32, colors (N, 3) uint8, age_frames (N,) uint8, newest points
        cut by the budget). Budget goes newest first; an older frame gets an evenly spread subset of
        what is left.
        """
        parts_p, parts_c, parts_a = [], [], []
        left = max_points
        cut_newest = 0
        for age, frame in enumerate([newest, *reversed(self._history)]):
            if left <= 0:
                break
            n = frame.points_world.shape[0]
            keep = stride_subsample(n, left)
            if age == 0:
                cut_newest = n - keep.shape[0]
            pts = frame.points_world if keep.shape[0] == n else frame.points_world[keep]
            col = frame.colors if keep.shape[0] == n else frame.colors[keep]
            if age > 0:
                w = np.float32(self.fade * age / self.frames)  # 0 < w ≤ fade
                col = (col.astype(np.float32) * (1 - w) + _GREY * w + 0.5).astype(np.uint8)
            parts_p.append(pts)
            parts_c.append(col)
            parts_a.append(np.full(pts.shape[0], age, dtype=np.uint8))
            left -= pts.shape[0]
        if self.frames > 0:
            self._history.append(newest)
        if len(parts_p) == 1:
            return parts_p[0], parts_c[0], parts_a[0], cut_newest
        return np.concatenate(parts_p), np.concatenate(parts_c), np.concatenate(parts_a), cut_newest
