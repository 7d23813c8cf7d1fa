"""The ground-plane GICP fit (`align_planar`) on point sets with known answers.

Most tests use an exact target: a handful of points on a dyadic grid (coordinates that are sums
of powers of two) with diagonal covariances chosen so that every sum the fit forms is exact in
float64. Then the information matrix, the residuals and the first Gauss–Newton step have values
the test knows to the last bit: a pair exactly `max_correspondence_m` away, an eigenvalue exactly
`min_information`, a step exactly the 1e-4 convergence tolerance.

With `C_target = C_source = diag(1/2, 1/4, 1/2)` m² and no yaw, `C = diag(1, 1/2, 1)` and the
weight `W = C⁻¹ = diag(1, 2, 1)`; for pairs at `d` from the pivot the information is
`H = Σ Jᵀ W J` with `J = [[1, 0, -d_y], [0, 1, d_x], [0, 0, 0]]`.
"""

from __future__ import annotations

import numpy as np
import pytest
import small_gicp

from rf.frames import se2_to_se3, yaw_of
from rf.localise import LocaliseConfig
from rf.localise.localiser import prepare_source
from rf.localise.planar_gicp import align_planar
from rf.localise.target import RegistrationTarget

IDENTITY = se2_to_se3(0.0, 0.0, 0.0)
HALF_COV = np.diag([0.5, 0.25, 0.5])  # each side's covariance: their sum is diag(1, 1/2, 1), W = diag(1, 2, 1)
W = np.diag([1.0, 2.0, 1.0])
# Six points 1 m from the origin (the pivot): H = diag(6, 12, 8) exactly (x: 6 × 1; y: 6 × 2;
# yaw: 4 × W_xx × d_y² + 2 × W_yy × d_x²), no cross terms (the points are symmetric).
SIX = np.array([(0, -1, 0), (0, 1, 0), (0, -1, 0.5), (0, 1, 0.5), (-1, 0, 0.5), (1, 0, 0.5)], float)
# Eight: two at the pivot and six with the x = ±1 pair at ±0.5: H = diag(8, 16, 5) (yaw: 4 × 1 + 2 × 2 × 0.25).
EIGHT = np.array([(0, 0, 0), (0, 0, 0.5), (0, -1, 0), (0, 1, 0), (0, -1, 0.5), (0, 1, 0.5), (-0.5, 0, 0.5),
                  (0.5, 0, 0.5)], float)


def exact_target(points: np.ndarray) -> RegistrationTarget:
    points = np.asarray(points, float)
    covs = np.tile(HALF_COV, (points.shape[0], 1, 1))
    tree = small_gicp.KdTree(points)
    return RegistrationTarget(points, covs, small_gicp.PointCloud(points), tree, points, tree, 0.0, False)


def fit(target_points, source_points, max_iterations=1, max_correspondence_m=0.5, min_information=0.0,
        pivot_xy=(0.0, 0.0), T_init=IDENTITY):
    source = np.asarray(source_points, float)
    covs = np.tile(HALF_COV, (source.shape[0], 1, 1))
    return align_planar(exact_target(target_points), source, covs, T_init, np.array(pivot_xy),
                        max_correspondence_m, max_iterations, min_information)


def expected_information(points: np.ndarray, pivot_xy) -> np.ndarray:
    """The (3,) ascending eigenvalues of Σ Jᵀ W J for pairs at `points` (world), yaw about `pivot_xy`."""
    H = np.zeros((3, 3))
    for p in points:
        dx, dy = p[0] - pivot_xy[0], p[1] - pivot_xy[1]
        J = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 0.0]])
        H += J.T @ W @ J
    return np.linalg.eigvalsh(H)


def test_a_fit_started_at_the_truth_stops_at_once_with_its_geometrys_information() -> None:
    """Source = target: no residual, a zero step, converged in one iteration with every point
    paired; the information is that of the points about the pivot (0.25, -0.5) m, not the
    origin, read off the x and y of each point (the points stand at three heights)."""
    points = np.array([(0, -1, 0), (0, 1, 0.25), (0, -1, 0.5), (0.5, 1, 0.5), (-1, 0, 0.5), (1, 0.25, 0.75),
                       (1, -0.5, 0.25), (-0.5, 0.5, 0.75)], float)
    pivot = (0.25, -0.5)
    result = fit(points, points, max_iterations=5, max_correspondence_m=0.25, pivot_xy=pivot)
    assert (result.converged, result.iterations, result.pairs) == (True, 1, 8)
    np.testing.assert_array_equal(result.T_world_odom.as_matrix(), IDENTITY.as_matrix())
    np.testing.assert_allclose(result.information, expected_information(points, pivot), rtol=1e-12)
    # About the origin the same points read differently: the pivot is what the figures are taken at.
    assert not np.allclose(expected_information(points, (0.0, 0.0)), result.information, rtol=1e-3)
    assert result.held.shape == (0, 3)


def test_pairs_are_the_points_within_max_correspondence_m_of_the_target_bound_included() -> None:
    """Six points on the target (the first on the target's point 0) and four off it by 0.1 m,
    exactly 0.125 m, 0.2 m and 5 m: with max_correspondence_m = 0.125 the first eight pair."""
    off = np.array([(-0.1, 0, 0), (-0.125, 0, 0), (-0.2, 0, 0), (-5, 0, 0)]) + SIX[5]
    result = fit(SIX, np.concatenate([SIX, off]), max_correspondence_m=0.125)
    assert result.pairs == 8


def test_six_pairs_make_a_fit_and_five_do_not() -> None:
    """Six pairs are the least the fit takes (it then stops, converged, at the truth); with five
    it stops before a step: the seed back, not converged, no information and nothing held."""
    six = fit(SIX, SIX, max_iterations=3)
    assert (six.converged, six.iterations, six.pairs) == (True, 1, 6)
    np.testing.assert_allclose(six.information, [6.0, 8.0, 12.0])
    seed = se2_to_se3(0.01, 0.0, 0.0)  # 1 cm off, so a step would show
    five = fit(SIX, SIX[:5], max_iterations=3, T_init=seed)
    assert (five.converged, five.iterations, five.pairs) == (False, 1, 5)
    assert five.T_world_odom is seed
    np.testing.assert_array_equal(five.information, np.zeros(3))
    assert five.held.shape == (0, 3)


def test_no_iteration_allowed_returns_the_seed_with_nothing_counted() -> None:
    result = fit(SIX, SIX, max_iterations=0)
    assert (result.converged, result.iterations, result.pairs) == (False, 0, 0)
    assert result.T_world_odom is IDENTITY
    np.testing.assert_array_equal(result.information, np.zeros(3))
    assert result.held.shape == (0, 3)


@pytest.mark.parametrize("axis", ["x", "y", "yaw"])
def test_a_first_step_of_exactly_the_tolerance_is_not_converged(axis: str) -> None:
    """Target points placed so the first Gauss–Newton step is exactly 1e-4 (m along x or y, or rad):
    the fit is converged only once a step is below that (the next one), so with one iteration
    it is not, and the step taken is exactly the one planned. Each step is the weighted mean of
    the residuals: exact here (the residuals are 1e-4 times a power of two)."""
    if axis == "x":  # EIGHT, H_xx = 8: the two at the pivot (no lever for yaw) moved 4e-4 in x
        source = EIGHT
        target = source.copy()
        target[:2, 0] = 4 * 1e-4
    elif axis == "y":  # EIGHT, H_yy = 16 (W_yy = 2): the same two moved 4e-4 in y
        source = EIGHT
        target = source.copy()
        target[:2, 1] = 4 * 1e-4
    else:  # SIX, H_yaw = 8: the two at (0, ±1, 0) moved ∓4e-4 in x (g_yaw = 2 × 4e-4, g_x = 0)
        source = SIX
        target = source.copy()
        target[:2, 0] = -4 * 1e-4 * source[:2, 1]
    one = fit(target, source, max_iterations=1)
    assert not one.converged and one.iterations == 1
    moved = (*one.T_world_odom.translation()[:2], yaw_of(one.T_world_odom))  # (x m, y m, yaw rad) from the identity
    planned = {"x": (1e-4, 0, 0), "y": (0, 1e-4, 0), "yaw": (0, 0, 1e-4)}[axis]
    assert moved == pytest.approx(planned, rel=1e-12, abs=1e-15)
    more = fit(target, source, max_iterations=5)
    assert more.converged and more.iterations == 2


def test_a_direction_with_information_exactly_min_information_is_solved_for() -> None:
    """H = diag(6, 12, 8): min_information = 8 holds x only (6 < 8); yaw's 8 counts as enough."""
    result = fit(SIX, SIX, min_information=8.0)
    assert result.held.shape == (1, 3)
    np.testing.assert_allclose(np.abs(result.held[0]), [1.0, 0.0, 0.0])


def test_a_known_planar_motion_of_a_room_is_recovered() -> None:
    """The room of test_localise_gates (walls at x, y = ±1 m) seen from odom, which is the world
    moved by (3 cm, -2 cm, 0.03 rad): the fit from the identity finds that motion, about a pivot
    off the room's centre, in a few iterations, every point paired."""
    from test_localise_gates import frame_points, target

    truth = se2_to_se3(0.03, -0.02, 0.03)
    world = frame_points()
    odom = world @ truth.inverse().rotation().as_matrix().T + truth.inverse().translation()
    source = prepare_source(odom, LocaliseConfig())
    points = np.asarray(source.points())[:, :3]
    result = align_planar(target(), points, np.asarray(source.covs())[:, :3, :3], IDENTITY,
                          np.array([0.4, -0.3]), 0.15, 20, 0.0)
    assert result.converged and 1 < result.iterations < 20 and result.pairs == points.shape[0]
    found = result.T_world_odom
    assert found.translation()[:2] == pytest.approx([0.03, -0.02], abs=1e-4)
    assert yaw_of(found) == pytest.approx(0.03, abs=1e-4)
