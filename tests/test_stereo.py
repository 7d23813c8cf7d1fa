"""The stereo stream: pair geometry from camera_info, SGBM depth against the simulator's truth,
its filters, pairing by stamp, the matching worker, and the sim link's `transport: stereo`."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.frames import camera_mount
from rf.fusion.errors import FusionInputError
from rf.fusion.stereo import StereoCamera, StereoMatcher, StereoMatcherConfig, refine_disparity
from rf.links.base import RgbdFrame
from rf.links.stereo_stream import StereoPair, StereoPairing, StereoWorker, stereo_frame
from rf.sim.camera import SimCamera
from rf.sim.config import SimLinkConfig
from rf.sim.link import SimLink
from rf.sim.world import SimWorld
from support import sim_into_fusion, wait_for

MOUNT = camera_mount(0.08, 0.0, 0.16)
HD720 = PinholeCamera.from_fov(np.radians(54.0), 1280, 720)


@pytest.fixture(scope="module")
def world() -> SimWorld:
    return SimWorld(SimLinkConfig(manual_step=True, transport="stereo"), MOUNT)


def _T_world_left(world: SimWorld, pose_2d: tuple[float, float, float]) -> vtf.SE3:
    from rf.frames import se2_to_se3

    return se2_to_se3(*pose_2d) @ world.T_base_camera


# ---- geometry ------------------------------------------------------------------------------------

def test_camera_infos_round_trip_and_q_reprojects_like_opencv() -> None:
    pair = StereoCamera(HD720, 0.063, HD720.cx)
    left, right = pair.camera_infos()
    assert right["p"][3] == pytest.approx(-HD720.fx * 0.063) and left["p"][3] == 0.0
    back = StereoCamera.from_camera_infos(left, right)
    assert back == pair
    ros1 = StereoCamera.from_camera_infos(*pair.camera_infos(ros_version=1))  # "P", not "p"
    assert ros1 == pair
    # Q of the pair = OpenCV's reprojection: reprojectImageTo3D of a disparity image agrees with the
    # depth image through the left camera's pinhole.
    d = np.full((720, 1280), 20.0, np.float32)
    d[100:200, 300:400] = 44.5
    xyz = cv2.reprojectImageTo3D(d, pair.Q)
    z = pair.left.fx * 0.063 / d
    np.testing.assert_allclose(xyz[..., 2], z, rtol=1e-5)
    u = np.arange(1280)[None, :]
    np.testing.assert_allclose(xyz[..., 0], (u - HD720.cx) * z / HD720.fx, rtol=1e-4, atol=1e-5)
    half = pair.scaled(640, 360)
    assert half.left == HD720.scaled(640, 360) and half.baseline_m == 0.063
    assert half.disparity_px(2.0) == pytest.approx(pair.disparity_px(2.0) / 2, rel=1e-9)


def test_camera_infos_that_are_not_a_rectified_pair_are_refused() -> None:
    left, right = StereoCamera(HD720, 0.063, HD720.cx).camera_infos()
    with pytest.raises(FusionInputError, match="baseline"):
        StereoCamera.from_camera_infos(right, left)  # swapped: negative baseline
    with pytest.raises(FusionInputError, match="baseline"):
        StereoCamera.from_camera_infos(left, left)  # the left's info twice: zero baseline
    shifted = {**right, "p": [*right["p"][:6], right["p"][6] + 3.0, *right["p"][7:]]}
    with pytest.raises(FusionInputError, match="not a rectified pair"):
        StereoCamera.from_camera_infos(left, shifted)  # rows not aligned (cy differs)
    with pytest.raises(FusionInputError, match="sizes differ"):
        StereoCamera.from_camera_infos(left, {**right, "width": 640})
    with pytest.raises(FusionInputError, match="12-element"):
        StereoCamera.from_camera_infos({k: v for k, v in left.items() if k != "p"}, right)


# ---- matching against the simulator's truth -----------------------------------------------------

def depth_errors(world: SimWorld, pose_2d, config: StereoMatcherConfig | None = None):
    pair = world.capture_stereo_at(pose_2d, 0.0)
    result = StereoMatcher(config or StereoMatcherConfig()).compute(pair.left, pair.right, pair.camera)
    truth = SimCamera(world.geometry, world.texture, result.camera.left, 0.1, 2.5).render(_T_world_left(world, pose_2d)).depth_m
    return result, truth


@pytest.mark.parametrize("true_px", [10.25, 10.75])
def test_subpixel_refinement_removes_sgbm_s_pull_to_whole_pixels(true_px: float) -> None:
    """A smooth random texture and its copy shifted by a quarter-pixel disparity: SGBM's own
    sub-pixel fit lands ~0.19-0.25 px off (toward whole pixels, measured), the refinement within
    0.05 px (p50) and 0.1 px (p95), every pixel kept."""
    rng = np.random.default_rng(0)
    h, w = 180, 320
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + 40)).astype(np.float32), (0, 0), 1.2)
    texture = (texture - texture.min()) * (255 / (texture.max() - texture.min()))
    columns = np.ascontiguousarray(np.broadcast_to(np.arange(w, dtype=np.float32) + 20, (h, w)))
    rows = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    left, right = (np.clip(cv2.remap(texture, columns + dx, rows, cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
                   for dx in (0.0, true_px))  # left u shows what right u − d does  # fmt: skip
    pair = StereoCamera(PinholeCamera(200, 200, 159.5, 89.5, w, h), 0.063, 159.5)
    sgbm = StereoMatcher(StereoMatcherConfig(scale=1.0, subpixel_iterations=0, smooth_radius_px=0, min_depth_m=0.5))
    disparity = sgbm.match(cv2.cvtColor(left, cv2.COLOR_GRAY2BGR), right, pair).disparity
    core = np.s_[20:-20, 40:-20]  # away from the borders (and the left edge, with no match)
    before = np.abs(disparity[core] - true_px)
    after = np.abs(refine_disparity(left, right, disparity)[core] - true_px)
    assert np.isfinite(after).all() and np.isfinite(before).all()
    assert np.median(before) > 0.15, np.percentile(before, [50, 95])
    assert np.median(after) < 0.05 and np.percentile(after, 95) < 0.1, np.percentile(after, [50, 95])


def wall_at(world: SimWorld, distance_m: float) -> tuple[float, float, float]:
    """The base where the left camera faces the east room wall square-on from `distance_m`."""
    return (float(world.geometry.room_half_xy[0]) - distance_m - 0.08, 1.45, 0.0)


def wall_errors(world: SimWorld, config: StereoMatcherConfig | None = None) -> tuple[np.ndarray, float]:
    """(|depth error| of the matched wall pixels, m; the share matched) over a wall square-on at 1.8–2.2 m."""
    errors, matched_share = [], []
    for distance_m in (1.8, 1.9, 2.0, 2.1, 2.2):
        result, truth = depth_errors(world, wall_at(world, distance_m), config)
        assert result.depth_m.shape == (360, 640) and result.color.shape == (360, 640, 3)
        wall = np.abs(truth - distance_m) < 0.1  # the wall's pixels (the corridor's sides are nearer)
        assert wall.sum() > 20_000
        z = result.depth_m[wall]
        matched = np.isfinite(z)
        matched_share.append(matched.mean())
        errors.append(np.abs(z[matched] - truth[wall][matched]))
    return np.concatenate(errors), float(min(matched_share))


def test_stereo_depth_of_a_wall_at_2m_is_within_its_bound(world) -> None:
    """HD720 JPEG pair matched at 640 x 360, a wall square-on at 1.8–2.2 m: the issue's target,
    p95 depth error over the pixels at that depth ≤ 2 cm (it needs the disparity within 0.11 px:
    fx·B = 22.3 px·m here), p50 ≤ 0.7 cm (measured 1.46 and 0.39), > 80 % matched at each distance
    (measured 85 % at 2.1 m, the fewest; 90 % there with the support check off).
    Without the edge-preserving smoothing the refined disparity's noise gives 2.9 cm, and SGBM's own
    sub-pixel fit (which locks toward whole pixels) 6.5 cm: both fail this test (bench_stereo)."""
    err, matched = wall_errors(world)
    assert matched > 0.8
    assert np.percentile(err, 95) <= 0.02 and np.median(err) <= 0.007, np.percentile(err, [50, 95])


def test_without_the_smoothing_the_wall_misses_its_bound(world) -> None:
    """What the smoothing buys, on the same wall: the refined disparity alone is > 2.5 cm p95."""
    err, _ = wall_errors(world, StereoMatcherConfig(smooth_radius_px=0))
    assert np.percentile(err, 95) > 0.025, np.percentile(err, [50, 95])


def test_stereo_depth_near_is_exact_to_millimetres_and_far_within_centimetres(world) -> None:
    """A corridor view (walls at a slant, floor, far wall): p95 error of the matched pixels by true
    depth; hardly anything matched is more than 0.3 m off (no phantom surfaces). Matched: 57 % of
    the pixels in range (67 % without the support check, which leaves out the rims of holes and
    edges: test_the_support_check_...)."""
    result, truth = depth_errors(world, (-1.5, 0.7, 0.0))
    ok = np.isfinite(result.depth_m) & (truth > 0)
    err, t = np.abs(result.depth_m - truth)[ok], truth[ok]
    assert np.percentile(err[t < 1.0], 95) < 0.01
    assert np.percentile(err[(t >= 1.0) & (t < 2.0)], 95) < 0.06
    assert ok.sum() > 0.55 * (truth > 0).sum()
    assert np.mean(err > 0.3) < 0.006  # edge fattening along depth edges


def occluded_in_right(world: SimWorld, pose_2d, camera: StereoCamera) -> np.ndarray:
    """(h, w) bool: left pixels whose surface point the right camera cannot see (something nearer
    covers it there), from both views' exact depth."""
    sim = SimCamera(world.geometry, world.texture, camera.left, 0.1, 2.5)
    T_left = _T_world_left(world, pose_2d)
    z_left = sim.render(T_left).depth_m
    z_right = sim.render(T_left @ vtf.SE3.from_translation(np.array([camera.baseline_m, 0.0, 0.0]))).depth_m
    v, u = np.mgrid[0 : z_left.shape[0], 0 : z_left.shape[1]]
    u_right = np.round(u - camera.disparity_px(np.where(z_left > 0, z_left, np.inf))).astype(int)
    seen = (z_left > 0) & (u_right >= 0)
    occluded = np.zeros(z_left.shape, bool)
    occluded[seen] = z_right[v[seen], u_right[seen]] < z_left[seen] - 0.05
    return occluded


@pytest.fixture(scope="module")
def corridor_strict(world):
    pose = (-1.5, 0.7, 0.0)
    strict, truth = depth_errors(world, pose)
    return pose, strict, truth, occluded_in_right(world, pose, strict.camera)


def guesses(result, truth: np.ndarray, occluded: np.ndarray) -> tuple[int, int]:
    """(occluded pixels given a depth, pixels more than 10 cm off)."""
    matched = np.isfinite(result.depth_m)
    off = matched & (truth > 0) & (np.abs(result.depth_m - truth) > 0.1)
    return int(np.count_nonzero(matched & occluded)), int(np.count_nonzero(off))


def test_filters_leave_occluded_pixels_without_depth(corridor_strict) -> None:
    """Beside a near wall's edge the left camera sees floor and walls the right one cannot: the
    shipped filters leave > 90 % of them without depth (SGBM's path costs would spread the
    neighbours' disparity into them), and < 1 % of matched pixels are more than 10 cm off."""
    _, strict, truth, occluded = corridor_strict
    assert occluded.sum() > 5000
    occluded_matched, off = guesses(strict, truth, occluded)
    assert occluded_matched < 0.1 * occluded.sum()
    assert off < 0.01 * np.count_nonzero(np.isfinite(strict.depth_m))


@pytest.fixture(scope="module")
def corridor_sgbm_only(world, corridor_strict):
    """The corridor matched by SGBM and its filters alone (the sub-pixel refinement and the support
    check, which leave out what they cannot fit, off: they would hide part of what a loosened filter
    lets through)."""
    pose, _, truth, occluded = corridor_strict
    return pose, depth_errors(world, pose, StereoMatcherConfig(subpixel_iterations=0, smooth_radius_px=0))[0], truth, occluded


@pytest.mark.parametrize("loosened", [{"lr_max_diff_px": 16}, {"uniqueness_ratio": 0}, {"speckle_window_px": 0}])
def test_each_filter_removes_guesses(world, corridor_sgbm_only, loosened) -> None:
    """Each filter on its own: loosened, more occluded pixels get a depth and more pixels are far
    off (measured: left-right check 637 → 797 occluded pixels matched, uniqueness 637 → 665,
    speckle 637 → 1020)."""
    pose, strict, truth, occluded = corridor_sgbm_only
    loose, _ = depth_errors(world, pose, StereoMatcherConfig(subpixel_iterations=0, smooth_radius_px=0, **loosened))
    s_occ, s_off = guesses(strict, truth, occluded)
    l_occ, l_off = guesses(loose, truth, occluded)
    assert l_occ + l_off > s_occ + s_off and l_occ > s_occ, (s_occ, s_off, l_occ, l_off)


def test_the_support_check_leaves_out_what_its_neighbours_do_not_bear_out(world, corridor_strict) -> None:
    """The confidence filter (`min_support`): pixels whose smoothing window stops short — beside
    depth edges, isolated values — are left out. Off (0), the corridor view's occluded pixels with
    a depth and matched pixels > 10 cm off are 592 and 593; on, 48 and 14, for 13 % fewer matched
    pixels (measured)."""
    pose, strict, truth, occluded = corridor_strict
    loose, _ = depth_errors(world, pose, StereoMatcherConfig(min_support=0.0))
    s_occ, s_off = guesses(strict, truth, occluded)
    l_occ, l_off = guesses(loose, truth, occluded)
    assert 4 * (s_occ + s_off) < l_occ + l_off and s_occ < l_occ and s_off < l_off, (s_occ, s_off, l_occ, l_off)
    kept = np.count_nonzero(np.isfinite(strict.depth_m)) / np.count_nonzero(np.isfinite(loose.depth_m))
    assert 0.8 < kept < 1.0, kept  # the price, in matched pixels


def test_a_blank_pair_gives_no_depth() -> None:
    """Nothing to match anywhere (a blank wall filling the view): no depth at all, not a guess."""
    pair = StereoCamera(HD720, 0.063, HD720.cx)
    grey = np.full((720, 1280, 3), 128, np.uint8)
    result = StereoMatcher().compute(grey, grey.copy(), pair, order="rgb")
    assert np.isfinite(result.depth_m).mean() < 0.01


def test_matching_range_follows_min_depth_and_scale() -> None:
    pair = StereoCamera(HD720, 0.063, HD720.cx)
    half = pair.scaled(640, 360)
    matcher = StereoMatcher(StereoMatcherConfig(min_depth_m=0.2))
    assert matcher.num_disparities(half) == 112  # 353.3 px · 0.063 m / 0.2 m = 111.3 → ×16
    assert StereoMatcher(StereoMatcherConfig(min_depth_m=0.5)).num_disparities(half) == 48
    full = StereoMatcher(StereoMatcherConfig(scale=1.0, min_depth_m=0.2))
    assert full.num_disparities(pair) == 224


def test_decode_is_at_the_matching_scale_and_bad_images_are_refused(world) -> None:
    pair = world.capture_stereo_at(wall_at(world, 2.0), 0.0)
    colour, grey = StereoMatcher(StereoMatcherConfig(scale=0.25)).decode(pair.left, pair.right)
    assert colour.shape == (180, 320, 3) and grey.shape == (180, 320)
    with pytest.raises(FusionInputError, match="right stereo image"):
        StereoMatcher().compute(pair.left, b"not a jpeg", pair.camera)
    with pytest.raises(FusionInputError, match="both be"):
        StereoMatcher().compute(pair.left, np.zeros((720, 1280, 3), np.uint8), pair.camera)
    small = StereoCamera(HD720.scaled(640, 480), 0.063, 319.5)  # camera_info of another aspect
    with pytest.raises(FusionInputError, match="camera_info"):
        StereoMatcher().compute(pair.left, pair.right, small)


# ---- pairing and the worker ----------------------------------------------------------------------

def test_pairing_by_stamp_never_pairs_different_grabs() -> None:
    got = []
    pairing = StereoPairing(0.001, lambda left, right, stamp: got.append((left, right, stamp)))
    pairing.add_left(1.0, "L1")
    pairing.add_right(1.0, "R1")  # exact
    pairing.add_right(2.0, "R2")  # right first
    pairing.add_left(2.0004, "L2")  # within the tolerance
    pairing.add_left(3.0, "L3")
    pairing.add_right(3.033, "R4")  # the next grab's right: never paired with L3
    pairing.add_left(3.033, "L4")
    assert got == [("L1", "R1", 1.0), ("L2", "R2", 2.0004), ("L4", "R4", 3.033)]
    assert pairing.unpaired == 1  # L3: its right was lost


def test_pairing_forgets_images_whose_partner_never_comes() -> None:
    got = []
    pairing = StereoPairing(0.001, lambda *pair: got.append(pair), keep=4)
    for k in range(10):
        pairing.add_left(float(k), f"L{k}")  # the right topic is silent
    assert got == [] and pairing.unpaired == 6
    pairing.add_right(9.0, "R9")
    assert got == [("L9", "R9", 9.0)] and pairing.unpaired == 9


def test_worker_matches_the_newest_pair_and_survives_a_bad_one(world) -> None:
    frames: list[RgbdFrame] = []
    worker = StereoWorker(StereoMatcherConfig(scale=0.25), frames.append)
    good = world.capture_stereo_at(wall_at(world, 2.0), 5.0)
    bad = StereoPair(4.0, b"garbage", good.right, good.camera)
    started = threading.Event()
    release = threading.Event()
    original = worker._publish

    def slow_publish(frame: RgbdFrame) -> None:  # holds the worker while pairs arrive
        started.set()
        release.wait(5)
        original(frame)

    worker._publish = slow_publish
    worker.start()
    try:
        worker.submit(good)
        started.wait(10)
        for k in range(5):  # while the worker is busy: only the newest of these is matched
            worker.submit(StereoPair(6.0 + k, good.left, good.right, good.camera))
        release.set()
        wait_for(lambda: len(frames) == 2, timeout_s=10, what="the newest pair matched")
        worker.submit(bad)
        wait_for(lambda: worker.stats.failed == 1, timeout_s=10, what="the bad pair counted")
        worker.submit(StereoPair(21.0, good.left, good.right, good.camera))
        wait_for(lambda: len(frames) == 3, timeout_s=10, what="matching after the bad pair")
    finally:
        release.set()
        worker.close()
    assert [f.stamp_s for f in frames] == [5.0, 10.0, 21.0]
    stats = worker.stats
    assert (stats.matched, stats.superseded, stats.failed) == (3, 4, 1)
    assert frames[0].depth.shape == (180, 320) and frames[0].color_order == "bgr"


# ---- the simulator's stereo transport -------------------------------------------------------------

def test_sim_world_renders_a_rectified_pair_with_its_camera_info(world) -> None:
    pose = wall_at(world, 2.0)
    left, right = world.render_stereo(pose)
    left_info, right_info = world.stereo_camera_infos()
    assert right_info["p"][3] == pytest.approx(-left_info["p"][0] * 0.063)
    pair = StereoCamera.from_camera_infos(left_info, right_info)
    np.testing.assert_allclose(pair.Q[3, 2], 1 / 0.063)
    # Rectified: a wall point's row is the same in both views, its column d = fx·B/z to the left
    # (the right camera sits at +x): the right image there shows what the left shows.
    v, u = np.mgrid[250:400, 500:780]  # on the wall 2 m ahead (the floor meets it at row ~416)
    z = left.depth_m[v, u]
    assert np.all(np.abs(z - 2.0) < 0.01)
    d = np.round(pair.disparity_px(2.0)).astype(int)
    assert right.depth_m[v, u - d] == pytest.approx(z, abs=1e-3)
    same_left = np.mean(np.all(right.color[v, u - d] == left.color[v, u], axis=-1))
    same_right = np.mean(np.all(right.color[v, u + d] == left.color[v, u], axis=-1))
    assert same_left > 0.6 and same_right < 0.2, (same_left, same_right)
    np.testing.assert_array_equal(left.color, world.camera.render(_T_world_left(world, pose)).color)


def test_manual_stepping_with_stereo_publishes_matched_frames(world) -> None:
    link = SimLink(SimLinkConfig(manual_step=True, transport="stereo", camera={"rate_hz": 10.0}), MOUNT)
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    link.start()
    for _ in range(25):
        link.step(0.01)
    link.close()
    assert len(frames) == 3
    f = frames[-1]
    assert f.depth.dtype == np.float32 and f.depth.shape == (360, 640) and f.camera == HD720.scaled(640, 360)
    assert np.isnan(f.depth).any() and 0.5 < np.isfinite(f.depth).mean()


def test_sim_link_threads_fuse_the_stereo_stream() -> None:
    """The whole sim path: render pair → JPEG → match on the worker → RgbdFrame → fusion."""
    config = SimLinkConfig(transport="stereo", camera={"rate_hz": 10.0, "stereo": {"matcher": {"scale": 0.25}}})
    with sim_into_fusion(config, MOUNT, pose_buffer_s=10.0) as (link, _, clouds):
        wait_for(lambda: len(clouds) >= 3, timeout_s=30, what="three fused stereo clouds")
    assert link.stereo is not None and link.stereo.stats.matched >= 3
    cloud = clouds[-1]
    assert cloud.points_world.shape[0] > 1000
    # The fused points lie on the maze's surfaces (the world's truth): matched at 320 x 180 here
    # (quick), where a disparity step is twice that of 640 x 360. A misplaced frame (mount, pose,
    # left/right swapped) is decimetres off.
    d, _ = link.world.geometry.nearest_surface(np.asarray(cloud.points_world, np.float64))
    assert np.median(d) < 0.02 and np.percentile(d, 95) < 0.08, np.percentile(d, [50, 95])


def test_only_the_stereo_camera_sees_the_grain(world) -> None:
    """The stereo transport's camera renders the maze with grain; the raw one (and the splats,
    built from the maze file) keep the plain texture."""
    assert world.maze.texture.grain_amp == 0.2 and world.scene_maze.texture.grain_amp == 0.0
    raw = SimWorld(SimLinkConfig(manual_step=True), MOUNT)
    assert raw.maze.texture.grain_amp == 0.0
    pose = wall_at(world, 2.0)
    grained = world.render_stereo(pose)[0].color[250:400, 500:780].reshape(-1, 3)
    plain = raw.render_stereo(pose)[0].color[250:400, 500:780].reshape(-1, 3)
    assert len(np.unique(grained, axis=0)) > 10 * len(np.unique(plain, axis=0))


def test_transport_is_validated() -> None:
    with pytest.raises(ValueError, match="transport"):
        SimLinkConfig(transport="smoke-signals")
