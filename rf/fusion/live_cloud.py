"""The product of the fusion pipeline: coloured points in the world frame, ready to draw."""

from __future__ import annotations

import dataclasses

import numpy as np
import viser.transforms as vtf

HIGHLIGHT_RGB = np.array([255, 0, 255], dtype=np.uint8)  # magenta: no maze surface or depth colormap uses it


@dataclasses.dataclass(frozen=True)
class LiveCloud:
    """One published live cloud: the newest frame's points, then (if a trail is on) older frames'.

    points_world: (N, 3) float32, world frame, metres.
    colors:       (N, 3) uint8 RGB. Trail frames are already faded: an older frame's colours are
                  blended toward mid-grey by `trail_fade · age / trail_frames`.
    age_frames:   (N,) uint8, 0 for the newest frame's points, k for the frame k captures older
                  (a renderer may use it for size or alpha).
    stamp_s:      capture time of the newest frame (`time.time()` seconds).
    processing_s: wall time the pipeline spent on the newest frame.
    dropped:      counts of the newest frame's points not drawn, per reason: "invalid" (no reading),
                  "out_of_range", "voxel" (merged into another point's voxel), "budget" (over
                  `max_points`; newer frames keep priority over the trail).
    T_world_camera: where the newest frame's camera was.
    new_mask:     (N,) bool, points the splat map does not explain (rf.localise.changes), or None
                  when change highlighting is off; `display_colors` paints them.

    The arrays may be shared with the pipeline's trail: they are read-only.
    """

    points_world: np.ndarray
    colors: np.ndarray
    age_frames: np.ndarray
    stamp_s: float
    processing_s: float
    dropped: dict[str, int]
    T_world_camera: vtf.SE3
    new_mask: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.points_world.shape[0])

    @property
    def frames(self) -> int:
        """How many frames this cloud is composed of (1 + trail frames present)."""
        return int(self.age_frames.max()) + 1 if len(self) else 1

    def display_colors(self, highlight_changes: bool) -> np.ndarray:
        """(N, 3) uint8 colours to draw: new points in `HIGHLIGHT_RGB` when asked and known."""
        if not highlight_changes or self.new_mask is None or not self.new_mask.any():
            return self.colors
        colors = self.colors.copy()
        colors[self.new_mask] = HIGHLIGHT_RGB
        return colors
