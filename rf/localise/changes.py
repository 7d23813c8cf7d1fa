"""Change highlighting: live points the splat map does not explain.

Distances are to the target's 1 cm grid of surface centres. Marking uses hysteresis, as an edge
detector does:

- a point farther than `threshold_m` from every map point is a seed candidate; it seeds only with
  at least `min_neighbours` other candidates within `cluster_radius_m`, so isolated depth speckle
  does not light up;
- a point farther than `grow_fraction × threshold_m` joins when it is connected, by steps of at most
  `cluster_radius_m` through such points, to a seed. This is what lights the foot of a new box:
  the bottom 5 cm of its sides lie within `threshold_m` of the floor's splats, but they hang
  together with the box above them, while floor depth noise does not reach a seed.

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
        loose = np.flatnonzero(distance > cfg.grow_fraction * cfg.threshold_m)  # (L,) indices into the cloud
        if loose.shape[0] == 0:
            return mask
        far = distance[loose] > cfg.threshold_m  # (L,) seed candidates among the loose points
        if not far.any():
            return mask
        pairs = cKDTree(points_world[loose]).query_pairs(cfg.cluster_radius_m, output_type="ndarray")  # (P, 2)
        both_far = far[pairs[:, 0]] & far[pairs[:, 1]]
        far_neighbours = np.bincount(pairs[both_far].ravel(), minlength=loose.shape[0])  # (L,)
        seeds = far & (far_neighbours >= cfg.min_neighbours)
        if not seeds.any():
            return mask
        graph = coo_matrix((np.ones(pairs.shape[0], dtype=bool), (pairs[:, 0], pairs[:, 1])), shape=(loose.shape[0],) * 2)
        _, component = connected_components(graph, directed=False)  # (L,) label per loose point
        seeded = np.zeros(component.max() + 1, dtype=bool)
        seeded[component[seeds]] = True
        mask[loose[seeded[component]]] = True
        return mask

    def mark(self, cloud: LiveCloud) -> LiveCloud:
        """The cloud with its `new_mask` set."""
        mask = self.new_mask(cloud.points_world)
        mask.setflags(write=False)
        return dataclasses.replace(cloud, new_mask=mask)
