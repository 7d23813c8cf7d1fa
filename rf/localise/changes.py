"""Change highlighting: live points the splat map does not explain.

Distances are to the target's 1 cm grid of surface centres. Marking uses hysteresis, as an edge
detector does:

- a point farther than `threshold_m` from every map point is a seed candidate; it seeds only with
  at least `min_neighbours` other candidates within `cluster_radius_m`, so isolated depth speckle
  does not light up;
- a point farther than `grow_fraction × threshold_m` joins when it lies within `threshold_m` of a
  seed of an object: a cluster of at least `grow_min_seeds` seeds. This is what lights the foot of
  a new box: the bottom 5 cm of its sides lie within `threshold_m` of the floor's splats, but
  within as much of the seeds on the box above them. Floor depth noise stays dark: it is not near
  an object's seeds, and speckle clusters are too small to grow (at 720p, growing from them lit
  2.5 % of an unchanged maze's points, against 0.15 % without growing). Growing on from grown
  points would flood: far-range noise past 2 cm forms a connected carpet.

The mask rides on the `LiveCloud` (`new_mask`); the viewer and the renderer paint those points in
the highlight colour while the "changes" layer is on.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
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
        distance = self.target.distance_m(points_world, self.threads)  # (N,)
        mask = np.zeros(distance.shape[0], dtype=bool)
        far = np.flatnonzero(distance > cfg.threshold_m)  # (F,) seed candidates, few in a known scene
        if far.shape[0] == 0:
            return mask
        candidates = points_world[far]
        # Speckle filter: a seed needs min_neighbours other candidates near it (counts include itself).
        counts = cKDTree(candidates).query_ball_point(candidates, cfg.cluster_radius_m, return_length=True)
        seeds = far[counts - 1 >= cfg.min_neighbours]
        if seeds.shape[0] == 0:
            return mask
        mask[seeds] = True
        # Grow from the seeds of objects (clusters of at least grow_min_seeds; depth speckle comes in
        # a few points): points past the lower threshold within threshold_m of such a seed. One step,
        # not chained: at 720p far-range depth noise past 2 cm forms a connected carpet.
        pairs = cKDTree(points_world[seeds]).query_pairs(cfg.cluster_radius_m, output_type="ndarray")  # (P, 2)
        graph = coo_matrix((np.ones(pairs.shape[0], dtype=bool), (pairs[:, 0], pairs[:, 1])), shape=(seeds.shape[0],) * 2)
        _, cluster = connected_components(graph, directed=False)  # (S,) cluster of each seed
        growers = seeds[np.bincount(cluster)[cluster] >= cfg.grow_min_seeds]
        if growers.shape[0] == 0:
            return mask
        loose = np.flatnonzero(distance > cfg.grow_fraction * cfg.threshold_m)  # (L,)
        gap, _ = cKDTree(points_world[growers]).query(points_world[loose], distance_upper_bound=cfg.threshold_m)
        mask[loose[np.isfinite(gap)]] = True
        return mask

    def mark(self, cloud: LiveCloud) -> LiveCloud:
        """The cloud with its `new_mask` set."""
        mask = self.new_mask(cloud.points_world)
        mask.setflags(write=False)
        return dataclasses.replace(cloud, new_mask=mask)
