"""Change highlighting: live points the splat map does not explain.

A live point farther than `threshold_m` from every map point (the target's 1 cm grid of surface
centres) is a candidate; it counts as new only with at least `min_neighbours` other candidates
within `cluster_radius_m`, so isolated depth speckle does not light up. The mask rides on the
`LiveCloud` (`new_mask`); the viewer and the renderer paint those points in the highlight colour
while the "changes" layer is on.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from rf.fusion.live_cloud import LiveCloud
from rf.localise.config import ChangeConfig
from rf.localise.target import RegistrationTarget


class ChangeMarker:
    def __init__(self, target: RegistrationTarget, config: ChangeConfig, threads: int = 1) -> None:
        self.target = target
        self.config = config
        self.threads = threads  # for the distance search, on the fusion worker every frame

    def new_mask(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points → (N,) bool: the map does not explain the point."""
        cfg = self.config
        far = self.target.distance_m(points_world, self.threads) > cfg.threshold_m
        idx = np.flatnonzero(far)
        if cfg.min_neighbours > 0 and idx.shape[0]:
            candidates = points_world[idx]
            counts = cKDTree(candidates).query_ball_point(candidates, cfg.cluster_radius_m, return_length=True)
            far[idx[counts - 1 < cfg.min_neighbours]] = False  # counts include the point itself
        return far

    def mark(self, cloud: LiveCloud) -> LiveCloud:
        """The cloud with its `new_mask` set."""
        mask = self.new_mask(cloud.points_world)
        mask.setflags(write=False)
        return dataclasses.replace(cloud, new_mask=mask)
