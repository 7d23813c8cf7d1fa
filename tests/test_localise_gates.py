"""The localiser's gates and its shown correction, in a synthetic square room with known geometry.

The room (walls at x = ±1 m and y = ±1 m, 0.5 m high, no floor) is the splat map; a live frame is
points on those walls (in odom = world at the true pose) plus, where a test asks, points at a known
distance off them. So each figure the localiser reports has a value the test knows: the fitness
(inliers within `inlier_m`), the jump a registration would make, the points left after thinning.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from rf.frames import se2_to_se3, yaw_of
from rf.fusion import LiveCloud, PoseBuffer
from rf.links.base import Odometry
from rf.localise import LocaliseConfig, Localiser, TargetConfig, build_target
from rf.localise.planar import RobotDelta, limit
from rf.scene.gaussians import GaussianScene

IDENTITY = se2_to_se3(0.0, 0.0, 0.0)
RATE_HZ = 10.0


def _wall_points(spacing_m: float, offset_m: float, walls: str = "xy") -> np.ndarray:
    """(N, 3) points on the room's walls (x = ±1 with 'x', y = ±1 with 'y') on a square grid."""
    along = np.arange(-1.0 + offset_m, 1.0, spacing_m)
    up = np.arange(offset_m, 0.5, spacing_m)
    a, z = (g.ravel() for g in np.meshgrid(along, up))
    faces = []
    for side in (-1.0, 1.0):
        if "x" in walls:
            faces.append(np.stack([np.full_like(a, side), a, z], axis=1))
        if "y" in walls:
            faces.append(np.stack([a, np.full_like(a, side), z], axis=1))
    return np.concatenate(faces)


def room_target(walls: str = "xy"):
    means = _wall_points(0.01, 0.005, walls).astype(np.float32)
    n = means.shape[0]
    scene = GaussianScene(
        means=means, log_scales=np.full((n, 3), math.log(0.005), np.float32),
        quats_wxyz=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
        opacity_logits=np.full(n, 3.0, np.float32), sh_dc=np.zeros((n, 3), np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32))
    return build_target(scene, TargetConfig())


TARGETS = {}


def target(walls: str = "xy"):
    if walls not in TARGETS:
        TARGETS[walls] = room_target(walls)
    return TARGETS[walls]


def frame_points(walls: str = "xy") -> np.ndarray:
    """A live frame's wall points: one per 5 cm source voxel (so thinning keeps each as it is)."""
    return _wall_points(0.05, 0.025, walls)


def outliers(distance_m: float) -> np.ndarray:
    """(28, 3) points `distance_m` inside the walls, 7 along each, symmetric (they pull the fit nowhere)."""
    along = np.arange(-0.6, 0.61, 0.2)
    inside = 1.0 - distance_m
    rows = []
    for s in (-1.0, 1.0):
        rows += [(s * inside, a, 0.25) for a in along] + [(a, s * inside, 0.25) for a in along]
    return np.array(rows)


def cloud(points: np.ndarray, stamp_s: float) -> LiveCloud:
    n = points.shape[0]
    return LiveCloud(points.astype(np.float32), np.zeros((n, 3), np.uint8), np.zeros(n, np.uint8), stamp_s, 0.0, {},
                     IDENTITY)


def localiser(start=IDENTITY, walls: str = "xy", **config) -> Localiser:
    """Robot standing at odom's origin; odom = world in truth; the localiser started at `start`."""
    poses = PoseBuffer()
    for k in range(100):  # 0 .. 9.9 s (the buffer keeps 10 s, gaps under 1 s)
        poses.add(Odometry(k / 10, IDENTITY, 0.0, 0.0))
    return Localiser(LocaliseConfig(rate_hz=RATE_HZ, **config), target(walls), start, IDENTITY, poses)


def run(loc: Localiser, points: np.ndarray, frames: int, first_s: float = 1.0):
    """Register `frames` frames of `points` 1/RATE_HZ apart; the registrations and the shown corrections."""
    out = []
    for k in range(frames):
        result = loc.process(cloud(points, first_s + k / RATE_HZ))
        out.append((result, loc.T_world_odom()))
    return out


# ------------------------------------------------------------------------------------ fitness
def test_fitness_counts_inliers_within_inlier_m() -> None:
    """28 points 10 cm off the walls (beyond inlier_m = 3 cm, within 0.1 m² and the 15 cm pairing
    distance), the rest on them: fitness is exactly the share on the walls."""
    points = np.concatenate([frame_points(), outliers(0.10)])
    (result, _), = run(localiser(), points, 1)
    assert result.status == "tracking", result
    expected = (result.points - 28) / result.points
    assert points.shape[0] - 20 < result.points <= points.shape[0]  # a point a voxel (a few merge at the corners)
    assert result.fitness == pytest.approx(expected, abs=1e-9)
    # Past inlier_m the same points count: the figure follows inlier_m, not a fixed radius.
    (wide, _), = run(localiser(inlier_m=0.12), points, 1)
    assert wide.fitness == 1.0
    # 2 cm off: inside inlier_m, inliers.
    (near, _), = run(localiser(), np.concatenate([frame_points(), outliers(0.02)]), 1)
    assert near.fitness == 1.0


def test_a_poor_fitness_is_refused() -> None:
    points = np.concatenate([frame_points(), outliers(0.10)])
    (result, shown), = run(localiser(se2_to_se3(0.02, 0.0, 0.0), min_fitness=0.99), points, 1)
    assert result.status == "lost" and "fitness" in result.reason
    np.testing.assert_allclose(shown.as_matrix(), se2_to_se3(0.02, 0.0, 0.0).as_matrix())


# ------------------------------------------------------------------------------------ the gates
@pytest.mark.parametrize("max_jump_m, refused", [(0.03, True), (0.05, False)])
def test_a_registration_that_would_jump_further_than_max_jump_m_is_refused(max_jump_m: float, refused: bool) -> None:
    """Started 4 cm off in a room that pins x, y and yaw: a perfect fit (fitness 1) that would move
    the robot 4 cm passes a 5 cm gate and is refused by a 3 cm one."""
    start = se2_to_se3(0.04, 0.0, 0.0)
    (result, shown), = run(localiser(start, max_jump_m=max_jump_m), frame_points(), 1)
    assert result.fitness == 1.0
    if refused:
        assert result.status == "lost" and "would move the robot 0.04 m" in result.reason, result
        np.testing.assert_allclose(shown.as_matrix(), start.as_matrix())
    else:
        assert result.status == "tracking", result


def test_a_degenerate_registration_passes_the_jump_gate_too() -> None:
    """Two walls (x = ±1) pin x but not y: a degenerate fit that would move the robot 4 cm across
    them is refused like any other, not taken along the observable direction."""
    start = se2_to_se3(0.04, 0.0, 0.0)
    loc = localiser(start, walls="x", max_jump_m=0.03)
    (result, shown), = run(loc, frame_points("x"), 1)
    assert result.status == "lost" and "would move" in result.reason, result
    np.testing.assert_allclose(shown.as_matrix(), start.as_matrix())
    (held, _), = run(localiser(start, walls="x"), frame_points("x"), 1)  # the same fit, a wide gate
    assert held.status == "degenerate"


def test_too_few_points_after_thinning_are_refused() -> None:
    points = frame_points()
    dense = np.concatenate([points[:60], points[:60] + [0.0, 0.0, 0.001]])  # 120 points, 60 voxels
    (result, _), = run(localiser(min_points=61), dense, 1)
    assert result.status == "lost" and result.reason == "60 points after thinning (need 61)"
    (enough, _), = run(localiser(min_points=60), dense, 1)
    assert "points after thinning" not in enough.reason


def test_a_fit_that_has_not_converged_within_max_iterations_is_refused() -> None:
    start = se2_to_se3(0.04, 0.0, 0.0)
    (result, shown), = run(localiser(start, max_iterations=1), frame_points(), 1)
    assert result.status == "lost" and "no convergence in 1 iterations" in result.reason, result
    np.testing.assert_allclose(shown.as_matrix(), start.as_matrix())
    (enough, _), = run(localiser(start, max_iterations=20), frame_points(), 1)
    assert enough.status == "tracking"


# ------------------------------------------------------------------------------------ shown correction
def test_reset_resets_the_estimate_so_the_shown_correction_stays_at_the_start() -> None:
    start = se2_to_se3(0.04, 0.0, 0.0)
    loc = localiser(start, smoothing_s=0.0)
    frames = run(loc, frame_points(), 10)
    assert np.hypot(*frames[-1][1].translation()[:2]) < 0.005  # it found the room
    loc.reset()
    np.testing.assert_allclose(loc.T_world_odom().as_matrix(), start.as_matrix())
    # Frames that are refused (too few points) must leave it there: nothing to glide back to.
    few = frame_points()[:10]
    after = run(loc, few, 5, first_s=3.0)
    assert all(r.status == "lost" for r, _ in after)
    for _, shown in after:
        np.testing.assert_allclose(shown.as_matrix(), start.as_matrix(), atol=1e-12)


@pytest.mark.parametrize("yaw_error_rad", [0.1, -0.1], ids=["counter-clockwise", "clockwise"])
def test_the_shown_turn_is_rate_bounded_both_ways(yaw_error_rad: float) -> None:
    config = dict(smoothing_s=0.0, max_rate_rps=0.2)
    loc = localiser(se2_to_se3(0.0, 0.0, yaw_error_rad), **config)
    frames = run(loc, frame_points(), 8)
    yaws = np.array([yaw_of(shown) for _, shown in frames])  # the first frame sets the clock: no step yet
    steps = np.diff(yaws)  # per 0.1 s frame, towards 0
    bound = 0.2 / RATE_HZ
    assert np.all(np.abs(steps) <= bound * (1 + 1e-9)), steps
    assert np.all(np.sign(steps[:3]) == -np.sign(yaw_error_rad)) and np.abs(steps[:3]).min() > 0.99 * bound, steps
    assert abs(yaws[-1]) < 0.005  # and it got there


def test_limit_bounds_the_turn_and_the_shift_in_both_directions() -> None:
    for sign in (1.0, -1.0):
        step = limit(RobotDelta(np.array([sign * 0.3, sign * 0.4]), sign * 0.5), 1.0, 0.1, 0.05)
        assert step.dyaw_rad == pytest.approx(sign * 0.05) and step.distance_m == pytest.approx(0.1)
        np.testing.assert_allclose(step.d_m, [sign * 0.06, sign * 0.08])
        small = limit(RobotDelta(np.array([sign * 0.01, 0.0]), sign * 0.01), 0.5, 0.1, 0.05)
        assert small.dyaw_rad == pytest.approx(sign * 0.005) and small.d_m[0] == pytest.approx(sign * 0.005)


# ------------------------------------------------------------------------------------ the state shown
def test_the_state_says_what_the_localiser_did_and_why() -> None:
    """Off (disabled, or no map) and why; lost before a frame; then each registration counted,
    the accepted ones and the last good stamp, the last fit's figures and the shown correction."""
    off = Localiser(LocaliseConfig(enabled=False), target(), IDENTITY, IDENTITY, PoseBuffer()).state()
    assert (off.status, off.reason) == ("off", "localise.enabled is false")
    no_map = Localiser(LocaliseConfig(), None, IDENTITY, IDENTITY, PoseBuffer()).state()
    assert (no_map.status, no_map.reason) == ("off", "no splat map to register to")
    loc = localiser(smoothing_s=0.0)
    before = loc.state()
    assert (before.status, before.reason, before.registrations, before.accepted) == ("lost", "no frame registered yet", 0, 0)
    assert before.fitness is None and before.information_min is None and before.last_good_stamp_s is None
    assert before.last_duration_s is None
    (good, _), (refused, shown) = run(loc, frame_points(), 1) + run(loc, frame_points()[:10], 1, first_s=1.5)
    assert good.status == "tracking" and refused.status == "lost"
    state = loc.state()
    assert (state.status, state.reason) == ("lost", refused.reason)
    assert (state.registrations, state.accepted, state.last_good_stamp_s) == (2, 1, 1.0)
    assert state.fitness == refused.fitness and state.information_min == refused.information_min
    assert state.last_duration_s == refused.duration_s and state.T_world_odom is shown
    (again, _), = run(loc, frame_points(), 1, first_s=2.0)
    state = loc.state()
    assert (state.status, state.reason) == ("tracking", again.reason) and state.fitness == again.fitness == 1.0
    assert (state.registrations, state.accepted, state.last_good_stamp_s) == (3, 2, 2.0)


def test_each_outcome_reports_its_frame_points_and_figures() -> None:
    """Tracking, held (degenerate) and each refusal: the frame's stamp, the points after thinning,
    the fit's fitness and information where a fit ran, the time it took (never a placeholder)."""
    start = se2_to_se3(0.04, 0.0, 0.0)
    (tracking, _), = run(localiser(smoothing_s=0.0), frame_points(), 1, first_s=2.5)
    n = tracking.points
    assert (tracking.stamp_s, tracking.status, tracking.reason, tracking.fitness) == (2.5, "tracking", "", 1.0)
    assert frame_points().shape[0] - 20 < n <= frame_points().shape[0] and tracking.information_min > 0
    (held, _), = run(localiser(start, walls="x"), frame_points("x"), 1, first_s=2.5)
    assert (held.stamp_s, held.status, held.fitness) == (2.5, "degenerate", 1.0) and held.points > 0
    assert held.information_min is not None and re.search(r"\(([+-]\d\.\d\d), ([+-]\d\.\d\d), ([+-]\d\.\d\d)\)", held.reason)
    direction = [float(v) for v in re.search(r"\(([+-]\d\.\d\d), ([+-]\d\.\d\d), ([+-]\d\.\d\d)\)", held.reason).groups()]
    assert abs(direction[1]) == 1.0 and direction[0] == 0.0  # the walls at x = ±1 leave y free
    (jump, _), = run(localiser(start, max_jump_m=0.03), frame_points(), 1, first_s=2.5)
    assert (jump.stamp_s, jump.status, jump.points, jump.fitness) == (2.5, "lost", n, 1.0)
    assert jump.information_min == pytest.approx(tracking.information_min, rel=0.05)
    points = np.concatenate([frame_points(), outliers(0.10)])
    (poor, _), = run(localiser(min_fitness=0.99), points, 1, first_s=2.5)
    assert (poor.stamp_s, poor.status, poor.points) == (2.5, "lost", n + 28) and poor.information_min is not None
    (few, _), = run(localiser(min_points=61), frame_points()[:60], 1, first_s=2.5)
    assert (few.stamp_s, few.status, few.points, few.fitness, few.information_min) == (2.5, "lost", 60, None, None)
    for result in (tracking, held, jump, poor, few):
        assert 0.0 < result.duration_s < 5.0, result


def test_the_shown_correction_follows_the_estimate_with_the_smoothing_time_constant() -> None:
    """Started 2 cm off, each good frame 0.1 s apart: the shown correction closes the gap by
    1 − exp(−0.1 / smoothing_s) a frame (no rate bound reached), the first frame only sets the clock."""
    smoothing_s = 0.5
    loc = localiser(se2_to_se3(0.02, 0.0, 0.0), smoothing_s=smoothing_s, max_rate_mps=1.0)
    xs = [shown.translation()[0] for _, shown in run(loc, frame_points(), 6)]
    keep = math.exp(-0.1 / smoothing_s)
    assert xs[0] == pytest.approx(0.02, abs=1e-9)
    np.testing.assert_allclose(xs[1:], [0.02 * keep ** k for k in range(1, 6)], atol=2e-4)  # (the fit's own error)
