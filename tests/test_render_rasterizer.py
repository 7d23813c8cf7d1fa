"""The rasteriser against closed-form splats and a straightforward per-pixel compositor."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.render.cameras import RenderCamera
from rf.render.projection import LOW_PASS_PX2, MIN_ALPHA, project
from rf.render.rasterizer import MAX_ALPHA, MIN_TRANSMITTANCE, RasterSettings
from rf.render.renderer import Renderer, RenderSettings
from rf.render.sh import sh_to_rgb
from rf.scene.sh import SH_C1, eval_sh
from rf.scene.synthetic import random_scene
from tests.render_scenes import gaussians

IDENTITY = vtf.SE3.identity()  # camera frame = world frame: x right, y down, z forward


def _camera(width: int = 64, height: int = 48, f: float = 100.0, cx: float = 40.3, cy: float = 20.7) -> RenderCamera:
    return RenderCamera.from_pose(IDENTITY, PinholeCamera(f, f, cx, cy, width, height))


def test_isotropic_gaussian_follows_the_ewa_falloff() -> None:
    cam = _camera()
    sigma, z, opacity = 0.03, 2.0, 0.7
    rgb, bg = np.array([0.9, 0.2, 0.1]), np.array([0.1, 0.2, 0.3])
    out = Renderer(gaussians([[0, 0, z]], [[sigma] * 3], [opacity], [rgb]), "cpu").render(cam, tuple(bg))

    var_px2 = (100.0 * sigma / z) ** 2 + LOW_PASS_PX2  # (f σ / z)² + 0.3
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    d2 = (u - 40.3) ** 2 + (v - 20.7) ** 2
    alpha = np.minimum(MAX_ALPHA, opacity * np.exp(-0.5 * d2 / var_px2))
    alpha = np.where(alpha >= MIN_ALPHA, alpha, 0.0)
    expected = alpha[..., None] * rgb + (1 - alpha[..., None]) * bg
    assert np.abs(out.rgb - expected).max() < 1e-3
    assert np.abs(out.alpha - alpha).max() < 1e-3
    assert np.allclose(out.depth[alpha > 0], z)
    assert np.all(np.isinf(out.depth[alpha == 0]))


def _centroid(channel: np.ndarray) -> tuple[float, float]:
    """Intensity-weighted (u, v) of one image channel, pixels."""
    v, u = np.indices(channel.shape)
    total = channel.sum()
    assert total > 0, "nothing was drawn in this channel"
    return float((u * channel).sum() / total), float((v * channel).sum() / total)


def test_offsets_land_on_the_expected_side_opencv_axes() -> None:
    cam = _camera(cx=31.5, cy=23.5)
    renderer = Renderer(gaussians([[0.3, 0, 2], [0, 0.3, 2.01]], [[0.02] * 3] * 2, [0.9, 0.9], [[1, 0, 0], [0, 1, 0]]), "cpu")
    out = renderer.render(cam).rgb
    # Pinhole: u = cx + f x / z, v = cy + f y / z (f = 100 px); +x camera → right, +y camera → down.
    assert _centroid(out[..., 0]) == pytest.approx((31.5 + 100 * 0.3 / 2, 23.5), abs=0.05)
    assert _centroid(out[..., 1]) == pytest.approx((31.5, 23.5 + 100 * 0.3 / 2.01), abs=0.05)

    # In the world of a look-at camera (+z up): world +y (left) is image left, world +z is up.
    look = RenderCamera.look_at([0, 0, 0], [2, 0, 0], RenderCamera.intrinsics_from_fov(64, 48, 60))
    k = look.intrinsics
    scene = gaussians([[2, 0.4, 0], [2, 0, 0.4]], [[0.02] * 3] * 2, [0.9, 0.9], [[1, 0, 0], [0, 1, 0]])
    out = Renderer(scene, "cpu").render(look).rgb
    assert _centroid(out[..., 0]) == pytest.approx((k.cx - k.fx * 0.4 / 2, k.cy), abs=0.05)
    assert _centroid(out[..., 1]) == pytest.approx((k.cx, k.cy - k.fy * 0.4 / 2), abs=0.05)


def test_nearer_gaussian_dominates_whatever_the_storage_order() -> None:
    cam = _camera(cx=31.5, cy=23.5)
    near = ([0, 0, 2.0], [0.1] * 3, 0.9, [1, 0, 0])
    far = ([0, 0, 3.0], [0.1] * 3, 0.9, [0, 0, 1])
    images = []
    for order in ((near, far), (far, near)):
        scene = gaussians([g[0] for g in order], [g[1] for g in order], [g[2] for g in order], [g[3] for g in order])
        images.append(Renderer(scene, "cpu").render(cam).rgb)
    centre = images[0][23, 31]
    assert centre[0] > 0.85 and centre[2] < 0.15  # red (near) over blue (far)
    np.testing.assert_array_equal(images[0], images[1])


def test_sh_degree_one_colour_follows_the_view_direction() -> None:
    sh_rest = np.zeros((1, 3, 3), np.float32)
    sh_rest[0] = [[0.3, -0.2, 0.1], [0.0, 0.4, -0.3], [0.5, 0.1, 0.2]]  # coefficient-major, RGB innermost
    dc = np.array([0.4, 0.5, 0.6])
    renderer = Renderer(gaussians([[0.2, -0.1, 0.3]], [[0.05] * 3], [0.99], [dc], sh_rest), "cpu")
    colours = []
    for eye in ([0.2, -2.0, 0.3], [2.2, -0.1, 1.3]):
        cam = RenderCamera.look_at(eye, [0.2, -0.1, 0.3], RenderCamera.intrinsics_from_fov(33, 33, 40))
        centre = renderer.render(cam).rgb[16, 16]
        d = np.array([0.2, -0.1, 0.3]) - np.array(eye)
        x, y, zz = d / np.linalg.norm(d)
        colour = np.maximum(dc + SH_C1 * (-y * sh_rest[0, 0] + zz * sh_rest[0, 1] - x * sh_rest[0, 2]), 0)
        np.testing.assert_allclose(centre, MAX_ALPHA * colour, atol=1e-4)  # alpha capped at 0.99, black bg
        colours.append(centre)
    assert np.abs(colours[0] - colours[1]).max() > 0.05  # it really is view dependent


@pytest.mark.parametrize("logit", [float(np.log(0.999 / 0.001)), 30.0])  # opacity 0.999, and 1.0 in float32
def test_alpha_is_clamped_so_near_opaque_splats_composite_without_nan_or_holes(logit: float) -> None:
    """Unclamped, alpha = 1 makes 1 − alpha = 0 and the weight α / (1 − α) · T a NaN (0 · inf)."""
    cam = _camera(cx=32.0, cy=24.0)  # the splats' centre falls exactly on pixel (32, 24)
    scene = gaussians([[0, 0, 2.0], [0, 0, 2.5]], [[0.2] * 3] * 2, [0.5, 0.9], [[1, 0, 0], [0, 0, 1]])
    scene.opacity_logits[0] = logit  # the front splat; the one behind it (0.9) shows through the clamp
    assert scene.opacities[0] >= 0.999
    renderer = Renderer(scene, "cpu")
    bg = np.array([0.0, 1.0, 0.0])
    out = renderer.render(cam, tuple(bg))
    assert np.isfinite(out.rgb).all() and np.isfinite(out.alpha).all()
    # At the centre the front alpha is the clamp, 0.99: 1 % of the light comes from behind it.
    w_back = (1 - MAX_ALPHA) * 0.9
    expected = MAX_ALPHA * np.array([1, 0, 0]) + w_back * np.array([0, 0, 1]) + (1 - MAX_ALPHA) * 0.1 * bg
    np.testing.assert_allclose(out.rgb[24, 32], expected, atol=1e-5)
    assert out.depth[24, 32] == pytest.approx((MAX_ALPHA * 2.0 + w_back * 2.5) / (MAX_ALPHA + w_back), abs=1e-4)
    # No holes: the whole footprint is covered at least as much as one clamped splat covers it.
    covered = np.hypot(*np.meshgrid(np.arange(64) - 32.0, np.arange(48) - 24.0)) <= 3.0
    assert (out.alpha[covered] >= MAX_ALPHA - 1e-5).all()
    np.testing.assert_allclose(out.rgb, _reference_composite(renderer, cam, bg), atol=2e-5)


def test_torch_sh_matches_the_scene_packages_numpy_eval_up_to_degree_three() -> None:
    scene = random_scene(200, sh_degree=3, seed=3)
    cam_pos = np.array([0.3, -4.0, 1.0])
    coeffs = torch.cat([torch.from_numpy(scene.sh_dc)[:, None], torch.from_numpy(scene.sh_rest)], dim=1)
    ours = sh_to_rgb(coeffs, torch.from_numpy(scene.means), torch.tensor(cam_pos, dtype=torch.float32))
    theirs = eval_sh(scene.sh_dc, scene.sh_rest, scene.means - cam_pos)
    np.testing.assert_allclose(ours.numpy(), theirs, atol=1e-5)


def _reference_composite(renderer: Renderer, cam: RenderCamera, bg: np.ndarray) -> np.ndarray:
    """Per-Gaussian loop over all pixels: the 3DGS blending rule written out in numpy."""
    k = cam.intrinsics
    T = cam.T_camera_world.as_matrix()
    R = torch.tensor(T[:3, :3], dtype=torch.float32)
    t = torch.tensor(T[:3, 3], dtype=torch.float32)
    proj = project(renderer.means, renderer.covars, renderer.opacities, R, t, k.fx, k.fy, k.cx, k.cy, k.width, k.height, 0.05, 1e3)
    colors = sh_to_rgb(renderer.sh[proj.ids], renderer.means[proj.ids], torch.tensor(cam.position_world, dtype=torch.float32)).numpy()
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    image = np.zeros((k.height, k.width, 3))
    trans = np.ones((k.height, k.width))
    done = np.zeros((k.height, k.width), bool)
    for i in np.argsort(proj.depth.numpy(), kind="stable"):
        (mx, my), (a, b, c) = proj.mean2d[i].numpy(), proj.conic[i].numpy()
        dx, dy = u - mx, v - my
        alpha = np.minimum(MAX_ALPHA, proj.opacity[i].item() * np.exp(-0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy))
        use = (alpha >= MIN_ALPHA) & ~done
        test_t = trans * (1 - alpha)
        stop = use & (test_t < MIN_TRANSMITTANCE)
        done |= stop
        use &= ~stop
        image[use] += (alpha * trans)[use, None] * colors[i]
        trans = np.where(use, test_t, trans)
    return image + trans[..., None] * bg


def test_tiles_match_a_per_pixel_reference_with_early_termination() -> None:
    rng = np.random.default_rng(7)
    n = 300
    means = np.c_[rng.uniform(-1, 1, n), rng.uniform(-0.7, 0.7, n), rng.uniform(1.5, 4, n)]
    scene = gaussians(means, rng.uniform(0.02, 0.25, (n, 3)), rng.uniform(0.3, 0.99, n), rng.uniform(0, 1, (n, 3)))
    scene.quats_wxyz[:] = rng.normal(size=(n, 4))  # anisotropic and rotated
    renderer = Renderer(scene, "cpu", RenderSettings(raster=RasterSettings(chunk_gaussians=8, max_chunk_gaussians=16)))
    cam = _camera(70, 50, 60.0, 34.5, 24.5)
    bg = np.array([0.2, 0.3, 0.4])
    out = renderer.render(cam, tuple(bg))
    ref = _reference_composite(renderer, cam, bg)
    assert out.stats.rounds > 3  # the chunks really were carried across rounds
    assert (out.alpha > 1 - 1e-3).mean() > 0.2  # and many pixels reached early termination
    np.testing.assert_allclose(out.rgb, ref, atol=2e-5)


def test_chunk_memory_stays_within_budget_far_below_pixels_times_gaussians() -> None:
    scene = random_scene(12_000, sh_degree=0, seed=1, extent_m=2.0)
    cam = RenderCamera.look_at([0, -5, 0.5], [0, 0, 0], RenderCamera.intrinsics_from_fov(64, 48, 40))
    small = RasterSettings(chunk_gaussians=16, max_chunk_gaussians=64, max_chunk_elements=16 * 256 * 2)
    out_small = Renderer(scene, "cpu", RenderSettings(raster=small)).render(cam)
    out_big = Renderer(scene, "cpu").render(cam)
    assert out_small.stats.visible > 5_000
    # H·W·N would be 64·48·12k ≈ 3.7e7 floats; every (B, K, P) temporary stayed within budget.
    assert out_small.stats.peak_chunk_elements <= small.max_chunk_elements
    assert out_small.stats.peak_chunk_elements * 1000 < 64 * 48 * scene.count
    np.testing.assert_allclose(out_small.rgb, out_big.rgb, atol=1e-5)


def test_near_plane_and_frustum_culling() -> None:
    cam = _camera(cx=31.5, cy=23.5)
    scene = gaussians([[0, 0, 0.01], [0, 0, -2], [50, 0, 2], [0, 0, 2]], [[0.05] * 3] * 4, [0.9] * 4, [[1, 1, 1]] * 4)
    out = Renderer(scene, "cpu").render(cam)
    assert out.stats.visible == 1  # behind/at the camera and far off-image are culled
    # A splat centred just off the image still shows its edge: culling has the radius as margin.
    edge = gaussians([[-(31.5 + 3) * 2 / 100, 0, 2]], [[0.05] * 3], [0.9], [[1, 1, 1]])
    assert Renderer(edge, "cpu").render(cam).rgb[23, 0].max() > 0.1


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_gaussians_are_dropped_not_smeared(bad: float) -> None:
    scene = gaussians([[0, 0, 2], [0.1, 0, 2]], [[0.05] * 3] * 2, [0.9, 0.9], [[1, 0, 0], [0, 1, 0]])
    scene.means[1, 0] = bad
    out = Renderer(scene, "cpu").render(_camera(cx=31.5, cy=23.5))
    assert np.all(np.isfinite(out.rgb)) and out.stats.visible == 1


def test_empty_scene_is_the_background() -> None:
    empty = random_scene(10, sh_degree=3).subset(np.zeros(10, bool))
    out = Renderer(empty, "cpu").render(_camera(33, 17), (0.5, 0.25, 1.0))
    np.testing.assert_array_equal(out.rgb, np.broadcast_to([0.5, 0.25, 1.0], (17, 33, 3)))
    assert np.all(np.isinf(out.depth)) and out.stats.visible == 0
