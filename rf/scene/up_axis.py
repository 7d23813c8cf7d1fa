"""Guess which way is up in a scene's own frame (for `rf info` and registration by hand).

Method:
1. Axis. Take the Gaussian centres inside the 1–99 % range of every coordinate (floaters would
   dominate the spread otherwise) and their principal axes. Captured facilities, rooms and
   tabletops are wider than they are tall, and floors and tables are planes, so the axis of
   least spread is taken as vertical.
2. Sign. Splats crowd on the floor (the largest surface every capture sees) and thin out towards
   the top, so the distribution of heights along the axis is skewed: its median lies nearer the
   floor than the middle of its range. Up points from the median towards the far end.
3. Floor. The axis of step 1 mixes in walls and furniture, so it is refined on the floor
   itself: the centres in a thin slab (3 % of the height range) at the low end are fitted with
   a plane (least squares, SVD), its normal becomes the axis, and this is repeated a few times.
4. The result is labelled with the nearest coordinate axis when within 25° of it (COLMAP/INRIA
   scenes are usually close to "-y": the first camera's y axis points down).

`flatness` (smallest / middle principal spread) says how trustworthy step 1 is: near 1 the scene
is as tall as it is wide and the axis is a guess; `skew` (|median − mid-range| / range) does the
same for step 2. A scene that is not a floor-dominated space (a single object, an outdoor
facade) can fool both — the guitar fixture, one upright object on a thin floor, comes out "-x"
where up is "-y"; registration from measured point pairs (`rf register`) is the real fix.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rf.scene.gaussians import GaussianScene

SNAP_DEG = 25.0
FLOOR_SLAB = 0.03  # floor slab thickness, as a fraction of the height range
REFINE_STEPS = 3
_AXES = ("x", "y", "z")


@dataclasses.dataclass(frozen=True)
class UpAxisEstimate:
    up: np.ndarray  # (3,) float64 unit vector in the scene frame
    label: str  # "+z", "-y", ... or "oblique" when not within SNAP_DEG of a coordinate axis
    flatness: float  # smallest / middle principal spread, in [0, 1]; small = confident axis
    skew: float  # |median − mid-range| / range of heights, in [0, 0.5]; large = confident sign


def estimate_up_axis(scene: GaussianScene) -> UpAxisEstimate:
    if scene.count < 10:
        raise ValueError(f"an up axis needs at least 10 Gaussians, the scene has {scene.count}")
    p = scene.means.astype(np.float64)  # (N, 3)
    lo, hi = np.percentile(p, [1, 99], axis=0)
    core = p[np.all((p >= lo) & (p <= hi), axis=1)]
    if len(core) < 10:
        core = p
    centred = core - core.mean(axis=0)
    _, sv, Vt = np.linalg.svd(centred, full_matrices=False)  # sv descending
    axis = Vt[2]
    flatness = float(sv[2] / sv[1]) if sv[1] > 0 else 1.0

    h = centred @ axis  # (M,) heights along the candidate axis
    h_lo, h_hi = np.percentile(h, [1, 99])
    span = max(h_hi - h_lo, 1e-12)
    offset = np.median(h) - 0.5 * (h_lo + h_hi)  # < 0: mass near the low end → up is +axis
    up = axis if offset <= 0 else -axis
    skew = float(abs(offset) / span)

    for _ in range(REFINE_STEPS):
        h = centred @ up
        floor = centred[np.abs(h - np.percentile(h, 2)) <= FLOOR_SLAB * span]
        if len(floor) < 50:
            break
        normal = np.linalg.svd(floor - floor.mean(axis=0), full_matrices=False)[2][2]
        up = normal if normal @ up > 0 else -normal

    i = int(np.argmax(np.abs(up)))
    label = "oblique"
    if np.degrees(np.arccos(min(1.0, abs(up[i])))) <= SNAP_DEG:
        label = ("+" if up[i] > 0 else "-") + _AXES[i]
    return UpAxisEstimate(up, label, flatness, skew)
