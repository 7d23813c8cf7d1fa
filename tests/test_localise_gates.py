"""The localiser's gates and its shown correction, in a synthetic square room with known geometry.

The room (walls at x = ±1 m and y = ±1 m, 0.5 m high, no floor) is the splat map; a live frame is
points on those walls (in odom = world at the true pose) plus, where a test asks, points at a known
distance off them. So each figure the localiser reports has a value the test knows: the fitness
(inliers within `inlier_m`), the jump a registration would make, the points left after thinning.
"""

from __future__ import annotations

import math
import queue
import re
import threading

import numpy as np
import pytest
import small_gicp
import viser.transforms as vtf

from rf.frames import se2_to_se3, yaw_of
from rf.fusion import LiveCloud, PoseBuffer
from rf.links.base import Odometry
from rf.localise import LocaliseConfig, Localiser, TargetConfig, build_target
from rf.localise.localiser import Registration, prepare_source
from rf.localise.planar import RobotDelta, delta_at, limit
from rf.localise.planar_gicp import align_planar
from rf.localise.target import RegistrationTarget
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


def cloud(points: np.ndarray, stamp_s: float, T_world_camera=IDENTITY) -> LiveCloud:
    n = points.shape[0]
    return LiveCloud(points.astype(np.float32), np.zeros((n, 3), np.uint8), np.zeros(n, np.uint8), stamp_s, 0.0, {},
                     T_world_camera)


def localiser(start=IDENTITY, walls: str = "xy", **config) -> Localiser:
    """Robot standing at odom's origin; odom = world in truth; the localiser started at `start`."""
    poses = PoseBuffer()
    for k in range(100):  # 0 .. 9.9 s (the buffer keeps 10 s, gaps under 1 s)
        poses.add(Odometry(k / 10, IDENTITY, 0.0, 0.0))
    return Localiser(LocaliseConfig(**{"rate_hz": RATE_HZ, **config}), target(walls), start, IDENTITY, poses)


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


def test_min_points_below_the_covariance_neighbours_is_a_config_error() -> None:
    """A frame with fewer points than target.neighbours gets no covariances: min_points must refuse it."""
    with pytest.raises(ValueError, match=re.escape("min_points (9) must be at least target.neighbours (10)")):
        LocaliseConfig(min_points=9, target=TargetConfig(neighbours=10))
    assert LocaliseConfig(min_points=10, target=TargetConfig(neighbours=10)).min_points == 10


def test_a_fit_that_has_not_converged_within_max_iterations_is_refused() -> None:
    start = se2_to_se3(0.04, 0.0, 0.0)
    (result, shown), = run(localiser(start, max_iterations=1), frame_points(), 1)
    assert result.status == "lost" and "no convergence in 1 iterations" in result.reason, result
    np.testing.assert_allclose(shown.as_matrix(), start.as_matrix())
    (enough, _), = run(localiser(start, max_iterations=20), frame_points(), 1)
    assert enough.status == "tracking"
    # The refusal still reports the frame's points and the fit's figures (one step from 4 cm off
    # already lies within inlier_m; its information, of the same room, near the converged one).
    assert result.points == enough.points and result.fitness == 1.0
    assert result.information_min == pytest.approx(enough.information_min, rel=0.05)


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
    assert state.information_min == again.information_min > 0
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
    assert held.information_min < LocaliseConfig().min_information <= tracking.information_min  # the weakest direction
    assert re.search(r"\(([+-]\d\.\d\d), ([+-]\d\.\d\d), ([+-]\d\.\d\d)\)", held.reason)
    direction = [float(v) for v in re.search(r"\(([+-]\d\.\d\d), ([+-]\d\.\d\d), ([+-]\d\.\d\d)\)", held.reason).groups()]
    assert abs(direction[1]) == 1.0 and direction[0] == 0.0  # the walls at x = ±1 leave y free
    (jump, _), = run(localiser(start, max_jump_m=0.03), frame_points(), 1, first_s=2.5)
    assert (jump.stamp_s, jump.status, jump.points, jump.fitness) == (2.5, "lost", n, 1.0)
    assert jump.information_min == pytest.approx(tracking.information_min, rel=0.05)
    points = np.concatenate([frame_points(), outliers(0.10)])
    (poor, _), = run(localiser(min_fitness=0.99), points, 1, first_s=2.5)
    assert (poor.stamp_s, poor.status, poor.points) == (2.5, "lost", n + 28) and poor.information_min is not None
    assert poor.fitness == pytest.approx(n / (n + 28))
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


# ------------------------------------------------------------------------------------ bounds at their values
def test_a_fitness_of_exactly_min_fitness_is_enough() -> None:
    points = np.concatenate([frame_points(), outliers(0.10)])
    (first, _), = run(localiser(min_fitness=0.0), points, 1)
    assert 0.9 < first.fitness < 1.0
    (again, _), = run(localiser(min_fitness=first.fitness), points, 1)  # the same frame, the same fit
    assert again.status == "tracking" and again.fitness == first.fitness


def test_a_jump_of_exactly_max_jump_m_is_allowed() -> None:
    """The jump the localiser's own fit makes from 4 cm off (prepare_source and align_planar, as
    _register calls them, about the robot at the seed), then that jump as the gate."""
    start = se2_to_se3(0.04, 0.0, 0.0)
    cfg = LocaliseConfig()
    source = prepare_source(frame_points().astype(np.float32), cfg)  # the live cloud's float32 points, in odom = world
    pivot_xy = start.translation()[:2]  # the robot stands at odom's origin
    fit = align_planar(target(), np.asarray(source.points())[:, :3], np.asarray(source.covs())[:, :3, :3], start,
                       pivot_xy, cfg.max_correspondence_m, cfg.max_iterations, cfg.min_information, cfg.threads)
    jump_m = delta_at(fit.T_world_odom, start, pivot_xy).distance_m
    assert jump_m == pytest.approx(0.04, abs=1e-3)
    (result, _), = run(localiser(start, max_jump_m=jump_m), frame_points(), 1)
    assert result.status == "tracking", result
    (over, _), = run(localiser(start, max_jump_m=jump_m * (1 - 1e-9)), frame_points(), 1)
    assert over.status == "lost" and "would move" in over.reason  # (the same jump: this fit is the localiser's)


def test_the_fitness_counts_a_point_exactly_inlier_m_off_as_an_inlier() -> None:
    """An exact room (walls at x, y = ±1 m, points on a 1/16 m grid, a target point under each
    source point): the fit starts at the truth and does not move (zero residuals), so after it one
    point placed exactly inlier_m = 1/8 m inside a wall, beyond max_correspondence_m (it does not
    pull the fit), is exactly inlier_m from its nearest target point."""
    along = np.arange(-15, 16) / 16
    up = np.arange(0, 9) / 16
    a, z = (g.ravel() for g in np.meshgrid(along, up))
    walls = np.concatenate([np.c_[np.full_like(a, side), a, z] if axis == "x" else np.c_[a, np.full_like(a, side), z]
                            for side in (-1.0, 1.0) for axis in "xy"])
    tree = small_gicp.KdTree(walls)
    exact = RegistrationTarget(walls, np.tile(np.eye(3) * 1e-4, (walls.shape[0], 1, 1)), small_gicp.PointCloud(walls),
                               tree, walls, tree, 0.0, False)
    inside = np.array([[1.0 - 1 / 8, 0.0, 0.25]])  # 1/8 m from (1, 0, 0.25)
    poses = PoseBuffer()
    poses.add(Odometry(1.0, IDENTITY, 0.0, 0.0))
    config = LocaliseConfig(inlier_m=1 / 8, max_correspondence_m=1 / 16, min_information=0.0)
    result = Localiser(config, exact, IDENTITY, IDENTITY, poses).process(cloud(np.concatenate([walls, inside]), 1.0))
    assert result.points == walls.shape[0] + 1
    assert result.fitness == 1.0, result


# ------------------------------------------------------------------------------------ more of the gates
def test_a_room_seen_from_an_odom_away_from_the_world_tracks_with_full_fitness() -> None:
    """odom is the world moved by (0.3 m, -0.2 m, 0.1 rad) (the camera, at odom's origin, stands
    there in the world); the localiser starts 2 cm off that and takes the room's fit: the
    fitness is measured with the points placed by the fitted correction, translation included."""
    truth = se2_to_se3(0.3, -0.2, 0.1)
    loc = localiser(se2_to_se3(0.32, -0.2, 0.1), smoothing_s=0.0, max_rate_mps=1.0)
    results = [loc.process(cloud(frame_points(), 1.0 + k / RATE_HZ, truth)) for k in range(3)]
    assert all(r.status == "tracking" and r.fitness == 1.0 for r in results), results
    assert loc.T_world_odom().translation()[:2] == pytest.approx([0.3, -0.2], abs=1e-3)


def test_every_direction_held_is_named_in_the_reason() -> None:
    """min_information above every eigenvalue: all three directions are held, each listed."""
    (held, _), = run(localiser(min_information=1e12), frame_points(), 1)
    assert held.status == "degenerate"
    tuples = r"\([+-]\d\.\d\d, [+-]\d\.\d\d, [+-]\d\.\d\d\)"
    assert re.fullmatch(rf"held along \(x, y, yaw\) {tuples}, {tuples}, {tuples}: information \d+ < 1000000000000",
                        held.reason), held.reason


def test_frames_closer_than_a_rate_hz_period_are_skipped_and_a_clock_step_back_is_not() -> None:
    """Frames 1/rate_hz apart register; one 0.05 s after the last, or with its very stamp, is
    skipped (the bound is 0.95 / rate_hz); one stamped before the last (the link's clock went
    back) registers."""
    loc = localiser()
    stamps = [1.0, 1.05, 1.0, 1.1, 0.5]
    registered = [loc.process(cloud(frame_points(), s)) is not None for s in stamps]
    assert registered == [True, False, False, True, True]


def test_a_frame_exactly_0_95_periods_after_the_last_registers() -> None:
    """rate_hz = 0.95: the bound 0.95 / rate_hz is exactly 1 s; frames at 1 s and 2 s both register."""
    loc = localiser(rate_hz=0.95)
    assert [loc.process(cloud(frame_points(), s)) is not None for s in (1.0, 2.0)] == [True, True]


def test_reset_to_a_pose_keeps_its_planar_part_and_skips_frames_from_before_not_before_s() -> None:
    loc = localiser(smoothing_s=0.0)
    run(loc, frame_points(), 1)
    assert loc.state().last_good_stamp_s == 1.0
    placed = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_rpy_radians(0.05, -0.03, 0.2), np.array([0.3, 0.2, 0.4]))
    loc.reset(placed, not_before_s=2.0)
    np.testing.assert_allclose(loc.T_world_odom().as_matrix(), se2_to_se3(0.3, 0.2, yaw_of(placed)).as_matrix(), atol=1e-12)
    state = loc.state()
    assert (state.status, state.reason, state.last_good_stamp_s) == ("lost", "no frame registered yet", None)
    assert loc.process(cloud(frame_points(), 1.95)) is None  # captured before the robot was placed
    assert loc.process(cloud(frame_points(), 2.0)) is not None  # at the placing's own time: after it


def test_with_no_smoothing_the_shown_correction_takes_the_estimate_in_one_step() -> None:
    loc = localiser(se2_to_se3(0.02, 0.0, 0.0), smoothing_s=0.0, max_rate_mps=1.0)
    xs = [shown.translation()[0] for _, shown in run(loc, frame_points(), 2)]
    assert xs[0] == pytest.approx(0.02, abs=1e-9)  # the first frame only sets the clock
    assert abs(xs[1]) < 2e-4  # at the estimate (within the fit's own error), not past it


def test_after_a_gap_the_shown_step_is_bounded_as_for_one_second() -> None:
    """Registrations 3 s apart: the rate bound allows max_rate_mps × 1 s (the gap is capped at 1 s),
    so the shown correction moves 1 cm of the 4 cm to the estimate, not 3 cm (or 2)."""
    loc = localiser(se2_to_se3(0.04, 0.0, 0.0), smoothing_s=0.0, max_rate_mps=0.01)
    (_, first), = run(loc, frame_points(), 1, first_s=1.0)
    (_, later), = run(loc, frame_points(), 1, first_s=4.0)
    assert first.translation()[0] == pytest.approx(0.04, abs=1e-9)
    assert np.hypot(*(later.translation()[:2] - first.translation()[:2])) == pytest.approx(0.01, rel=1e-9)


def test_delta_at_takes_the_point_on_the_ground() -> None:
    """A pitch of 0.1 rad about the world's y axis moves a point 1 m ahead on the floor (z = 0) by cos 0.1 − 1 in x."""
    pitched = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_y_radians(0.1), np.zeros(3))
    moved = delta_at(pitched, IDENTITY, np.array([1.0, 0.0]))
    np.testing.assert_allclose(moved.d_m, [math.cos(0.1) - 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("count", [10, 40])
def test_prepare_source_gives_covariances_from_target_neighbours_neighbours(count: int) -> None:
    """5 cm voxels, one point in each: the thinned cloud's covariances are small_gicp's over
    target.neighbours (10) neighbours — with exactly 10 points too — and not its default 20."""
    rng = np.random.default_rng(3)
    points = (rng.permutation(1000)[:count, None] // np.array([100, 10, 1]) % 10) * 0.05 + 0.025  # distinct cells
    cfg = LocaliseConfig()
    source = prepare_source(points, cfg)
    assert source.size() == count
    covs = np.asarray(source.covs())

    def estimated(neighbours: int) -> np.ndarray:
        cloud = small_gicp.PointCloud(np.asarray(source.points())[:, :3].copy())
        small_gicp.estimate_covariances(cloud, num_neighbors=neighbours)
        return np.asarray(cloud.covs())

    np.testing.assert_allclose(covs, estimated(cfg.target.neighbours), atol=1e-12)
    if count > 20:
        assert not np.allclose(covs, estimated(20), atol=1e-6)


# ------------------------------------------------------------------------------------ the worker
class _Recorded(Localiser):
    """A localiser whose registrations (on its worker's thread) land in a queue, after `gate` opens."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.results: queue.Queue = queue.Queue()
        self.gate = threading.Event()
        self.gate.set()

    def process(self, cloud: LiveCloud):
        self.gate.wait()
        try:
            result = super().process(cloud)
        except Exception as exc:  # to the test at once, not after its wait
            self.results.put(exc)
            raise
        self.results.put(result)
        return result


def _recorded(enabled: bool = True) -> _Recorded:
    poses = PoseBuffer()
    for k in range(20):
        poses.add(Odometry(k / 10, IDENTITY, 0.0, 0.0))
    return _Recorded(LocaliseConfig(enabled=enabled), target(), IDENTITY, IDENTITY, poses)


def _localiser_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "localiser"]


def test_submit_registers_the_cloud_on_the_localiser_thread_and_close_stops_it() -> None:
    before = _localiser_threads()
    loc = _recorded()
    loc.submit(cloud(frame_points(), 1.0))  # before start: dropped (no worker to wait for it)
    loc.start()
    (thread,) = set(_localiser_threads()) - set(before)  # named for thread dumps and the worker's log
    loc.submit(cloud(frame_points(), 1.5))
    result = loc.results.get(timeout=10)  # a registration takes ~50 ms: the bound only ends a hang
    assert isinstance(result, Registration) and result.stamp_s == 1.5 and result.status == "tracking"
    assert loc.state().registrations == 1
    loc.close()
    assert not thread.is_alive()
    loc.start()  # closed: stays closed, no new thread, no error
    assert set(_localiser_threads()) - set(before) == set()


def test_an_inactive_localiser_starts_no_thread() -> None:
    before = set(_localiser_threads())
    loc = _recorded(enabled=False)
    loc.start()
    assert set(_localiser_threads()) - before == set()
    loc.close()


def test_close_returns_after_its_timeout_while_a_registration_is_stuck() -> None:
    loc = _recorded()
    loc.gate.clear()  # the next registration blocks
    loc.start()
    loc.submit(cloud(frame_points(), 1.0))
    closer = threading.Thread(target=loc.close, args=(0.05,), daemon=True)
    try:
        closer.start()
        closer.join(timeout=10)  # generous: a hang, not a delay, is what this catches
        assert not closer.is_alive()
    finally:
        loc.gate.set()


def test_close_waits_five_seconds_by_default(monkeypatch) -> None:
    loc = _recorded()
    waits: list = []
    monkeypatch.setattr(loc._worker, "close", waits.append)
    loc.close()
    assert waits == [5.0]
