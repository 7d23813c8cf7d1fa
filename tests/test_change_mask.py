"""Change marking's bounds on exact distances: each inclusive or exclusive as the docstring says.

The map is a wall at x = 0 (points on a 1/64 m grid in y and z); a live point at (x, y, z) with y
and z on that grid is exactly |x| from it (dyadic coordinates: no rounding). Thresholds are powers
of two too, so a point can sit exactly on one.
"""

from __future__ import annotations

import numpy as np
import pytest
import small_gicp

from rf.localise import ChangeConfig, ChangeMarker
from rf.localise.target import RegistrationTarget

GRID_M = 1 / 64
THRESHOLD_M = 1 / 16  # 0.0625
CONFIG = ChangeConfig(threshold_m=THRESHOLD_M, grow_fraction=0.5, cluster_radius_m=1 / 32, min_neighbours=3,
                      grow_min_seeds=4)  # grow_fraction × threshold_m = 1/32 m


def wall_target() -> RegistrationTarget:
    ys, zs = np.meshgrid(np.arange(-16, 17) * GRID_M, np.arange(-16, 17) * GRID_M)
    points = np.c_[np.zeros(ys.size), ys.ravel(), zs.ravel()]
    tree = small_gicp.KdTree(points)
    covs = np.tile(np.eye(3), (points.shape[0], 1, 1))
    return RegistrationTarget(points, covs, small_gicp.PointCloud(points), tree, points, tree, 0.0, False)


WALL = wall_target()


def square(x_m: float, n: int = 4) -> np.ndarray:
    """The first `n` of a 2 × 2 square of points 1/64 m apart (all within cluster_radius_m of each other), `x_m` off the wall."""
    return np.array([(x_m, 0, 0), (x_m, GRID_M, 0), (x_m, 0, GRID_M), (x_m, GRID_M, GRID_M)])[:n]


def mask(points: np.ndarray, **changes) -> list[bool]:
    return ChangeMarker(WALL, CONFIG.model_copy(update=changes)).new_mask(np.asarray(points, float)).tolist()


def test_the_wall_gives_exact_distances() -> None:
    np.testing.assert_array_equal(WALL.distance_m(square(THRESHOLD_M)), [THRESHOLD_M] * 4)


def test_a_seed_must_lie_farther_than_threshold_m() -> None:
    assert mask(square(THRESHOLD_M)) == [False] * 4  # exactly threshold_m: explained by the map
    assert mask(square(THRESHOLD_M + GRID_M)) == [True] * 4


def test_a_seed_needs_min_neighbours_other_candidates() -> None:
    """Four points together: each has the 3 others near it; three: each has 2, too few."""
    assert mask(square(0.25)) == [True] * 4
    assert mask(square(0.25, 3)) == [False] * 3


def test_a_lone_far_point_is_new_with_min_neighbours_0() -> None:
    assert mask(square(0.25, 1), min_neighbours=0) == [True]
    assert mask(square(0.25, 1)) == [False]


def test_a_cluster_of_exactly_grow_min_seeds_grows_and_a_smaller_one_does_not() -> None:
    """Seeds 5/64 m off the wall; a point 3/64 m off (past grow_fraction × threshold_m, not a seed
    candidate) 2/64 m from them joins an object of grow_min_seeds seeds, not a smaller one."""
    loose = [(3 * GRID_M, 0, 0)]
    seeds = square(5 * GRID_M)
    assert mask(np.concatenate([seeds, loose])) == [True] * 5
    assert mask(np.concatenate([seeds, loose]), grow_min_seeds=5) == [True] * 4 + [False]
    # One seed of its own is an object when grow_min_seeds is 1.
    lone = np.concatenate([square(5 * GRID_M, 1), loose])
    assert mask(lone, min_neighbours=0, grow_min_seeds=1) == [True, True]
    assert mask(lone, min_neighbours=0, grow_min_seeds=2) == [True, False]


def test_a_point_joins_only_farther_than_grow_fraction_of_threshold_m_from_the_map() -> None:
    seeds = square(5 * GRID_M)
    at_bound = [(2 * GRID_M, 0, 0)]  # exactly grow_fraction × threshold_m (1/32 m) off the wall
    assert WALL.distance_m(np.array(at_bound)).tolist() == [CONFIG.grow_fraction * THRESHOLD_M]
    assert mask(np.concatenate([seeds, at_bound])) == [True] * 4 + [False]


def test_the_marked_clouds_mask_is_read_only() -> None:
    """The mask rides on a cloud that the viewer and the renderer read on other threads: none may edit it."""
    from test_localise_gates import cloud

    marked = ChangeMarker(WALL, CONFIG).mark(cloud(square(0.25), 1.0))
    assert marked.new_mask.tolist() == [True] * 4
    with pytest.raises(ValueError, match="read-only"):
        marked.new_mask[0] = False
