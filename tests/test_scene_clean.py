"""Clean-up operations, viser arrays and the up-axis estimate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree
import viser.transforms as vtf

from rf.frames import Sim3
from rf.scene import clean
from rf.scene.gaussians import GaussianScene
from rf.scene.synthetic import random_scene
from rf.scene.transform import transform_scene
from rf.scene.up_axis import estimate_up_axis
from rf.camera import PinholeCamera
from rf.render.cameras import RenderCamera
from rf.render.renderer import Renderer
from rf.scene.viser_arrays import MAX_GROWTH, covariances, importance, preview, preview_selection, to_viser
from rf.sim.maze import load_maze
from rf.sim.maze_scene import build_maze_scene


def test_crop_box_keeps_exactly_the_centres_inside() -> None:
    scene = random_scene(5000, 1, seed=1)  # uniform in [-1, 1]³
    out = clean.crop_box(scene, [-0.5, -1, 0], [0.5, 1, 1])
    inside = (np.abs(scene.means[:, 0]) <= 0.5) & (scene.means[:, 2] >= 0)
    assert out.count == int(inside.sum()) and 0 < out.count < scene.count
    assert np.array_equal(out.means, scene.means[inside])
    assert np.array_equal(out.sh_rest, scene.sh_rest[inside])
    with pytest.raises(ValueError, match="exceeds max"):
        clean.crop_box(scene, [1, 0, 0], [0, 1, 1])


def test_prune_opacity() -> None:
    scene = random_scene(2000, 0, seed=2)
    out = clean.prune_opacity(scene, 0.3)
    assert out.count == int((scene.opacities >= 0.3).sum()) and np.all(out.opacities >= 0.3)
    assert clean.prune_opacity(scene, 0.0).count == scene.count
    with pytest.raises(ValueError):
        clean.prune_opacity(scene, 1.5)


def test_remove_floaters_drops_isolated_gaussians_only() -> None:
    rng = np.random.default_rng(3)
    scene = random_scene(3000, 0, seed=3, extent_m=1.0)
    floaters = rng.uniform(5, 10, (30, 3)) * rng.choice([-1, 1], (30, 3))  # far from the cube, spread out
    means = np.concatenate([scene.means, floaters.astype(np.float32)])
    base = random_scene(3030, 0, seed=4)
    mixed = GaussianScene(means, base.log_scales, base.quats_wxyz, base.opacity_logits, base.sh_dc, base.sh_rest)
    mask = clean.floater_mask(mixed, k=8, std_ratio=2.0)
    assert mask[3000:].all()  # every floater found
    assert mask[:3000].mean() < 0.01  # the dense cube survives
    assert clean.remove_floaters(mixed, k=8).count == 3030 - int(mask.sum())


def test_drop_sh() -> None:
    scene = random_scene(10, 3)
    assert clean.drop_sh(scene, 1).sh_rest.shape == (10, 3, 3)
    assert np.array_equal(clean.drop_sh(scene, 2).sh_rest, scene.sh_rest[:, :8])
    assert clean.drop_sh(clean.drop_sh(scene, 0), 3).sh_degree == 0
    with pytest.raises(ValueError):
        clean.drop_sh(scene, 4)


def test_viser_arrays_match_a_per_gaussian_reference() -> None:
    scene = random_scene(200, 2, seed=5)
    splats = to_viser(scene)
    assert splats.centers.shape == (200, 3) and splats.covariances.shape == (200, 3, 3)
    assert splats.rgbs.shape == (200, 3) and splats.opacities.shape == (200, 1)
    for a in (splats.centers, splats.covariances, splats.rgbs, splats.opacities):
        assert a.dtype == np.float32
    assert splats.rgbs.min() >= 0 and splats.rgbs.max() <= 1
    for i in range(0, 200, 17):  # reference: viser's own SO3, one Gaussian at a time
        R = vtf.SO3(scene.quats_wxyz[i] / np.linalg.norm(scene.quats_wxyz[i])).as_matrix()
        S = np.diag(np.exp(scene.log_scales[i].astype(np.float64)))
        expected = R @ S @ S.T @ R.T
        assert np.allclose(splats.covariances[i], expected, rtol=1e-4, atol=1e-6 * np.abs(expected).max())
    eig = np.linalg.eigvalsh(covariances(scene).astype(np.float64))  # (N, 3) ascending
    assert np.allclose(eig, np.sort(scene.scales.astype(np.float64) ** 2, axis=1), rtol=1e-3)


def test_importance_is_opacity_times_volume() -> None:
    scene = random_scene(1000, 0, seed=7)
    volume = np.prod(scene.scales.astype(np.float64), axis=1)  # ∝ √det Σ
    np.testing.assert_allclose(importance(to_viser(scene)), scene.opacities * volume, rtol=1e-3)


def test_preview_keeps_each_voxels_most_important_gaussian_grown_for_the_ones_it_stands_for() -> None:
    scene = build_maze_scene(load_maze(), 40_000, seed=0)
    splats = to_viser(scene)
    keep, growth = preview_selection(splats, 4_000)
    assert 3_600 <= keep.shape[0] <= 4_000 and np.all(np.diff(keep) > 0)
    assert growth.min() >= 1.0 and growth.max() <= MAX_GROWTH
    small = preview(splats, 4_000)
    np.testing.assert_array_equal(small.centers, splats.centers[keep])
    np.testing.assert_allclose(small.covariances, splats.covariances[keep] * growth[:, None, None], rtol=1e-6)
    # Every Gaussian of the scene has one of the preview's near it (within its voxel: 8 cm at 4000).
    gaps, _ = cKDTree(small.centers).query(splats.centers)
    assert np.percentile(gaps, 99) < 0.14
    # It looks like the scene: rendered from the free camera's start, close to the whole one; the
    # most important 4000 alone (the room's big wall splats) miss the maze.
    camera = RenderCamera.look_at((-1.7, -1.7, 1.3), (0.2, 0.2, 0.0), PinholeCamera(250, 250, 160, 100, 320, 200))

    def rgb(s: GaussianScene) -> np.ndarray:
        return np.clip(Renderer(s, device="cpu").render(camera, (0.05, 0.05, 0.06)).rgb, 0, 1) * 255

    whole = rgb(scene)
    grown = dataclasses.replace(scene.subset(keep), log_scales=scene.log_scales[keep] + 0.5 * np.log(growth)[:, None])
    largest = scene.subset(np.argsort(-importance(splats))[:4_000])
    grown_error, largest_error = np.abs(rgb(grown) - whole).mean(), np.abs(rgb(largest) - whole).mean()
    assert grown_error < 25.0 and largest_error > 2 * grown_error
    assert preview(splats, 40_000) is splats and preview(splats, 50_000) is splats


def test_a_scene_too_spread_out_to_voxel_gets_no_preview() -> None:
    splats = to_viser(random_scene(5000, 0, seed=8))
    far = splats.centers.copy()
    far[0] = (1e6, 0.0, 0.0)  # a floater 1000 km out
    spread = dataclasses.replace(splats, centers=far)
    assert preview(spread, 500) is spread


def _room(up_axis_frame: Sim3 | None = None) -> GaussianScene:
    """A 6 × 5 × 2.5 m room, z up: dense floor, sparser walls and ceiling, furniture on the floor."""
    rng = np.random.default_rng(6)
    parts = [
        np.c_[rng.uniform(-3, 3, (12000, 2)) * [1, 5 / 6], np.zeros(12000)],  # floor
        np.c_[rng.uniform(-3, 3, (3000, 2)) * [1, 5 / 6], np.full(3000, 2.5)],  # ceiling
        np.c_[rng.uniform(-3, 3, 3000), np.full(3000, 2.5), rng.uniform(0, 2.5, 3000)],  # wall
        np.c_[rng.uniform(-1, 1, (4000, 2)), rng.uniform(0, 0.8, 4000)],  # table and boxes
    ]
    means = np.concatenate(parts).astype(np.float32)
    base = random_scene(len(means), 0, seed=7)
    scene = GaussianScene(means, base.log_scales, base.quats_wxyz, base.opacity_logits, base.sh_dc, base.sh_rest)
    return transform_scene(scene, up_axis_frame) if up_axis_frame else scene


def test_up_axis_of_a_z_up_room() -> None:
    estimate = estimate_up_axis(_room())
    assert estimate.label == "+z" and estimate.up[2] > 0.99
    assert estimate.flatness < 0.7 and estimate.skew > 0.05


def test_up_axis_of_a_colmap_like_y_down_room() -> None:
    # COLMAP/INRIA frame: world up is -y (and a small tilt, as a hand-held first camera has).
    R_scene_world = vtf.SO3.from_x_radians(np.pi / 2 + 0.1) @ vtf.SO3.from_z_radians(0.3)
    estimate = estimate_up_axis(_room(Sim3(1.0, R_scene_world, np.array([0.3, 1.0, -2.0]))))
    assert estimate.label == "-y"
    assert np.allclose(estimate.up, R_scene_world.as_matrix() @ [0, 0, 1], atol=0.02)


def test_up_axis_needs_enough_gaussians() -> None:
    with pytest.raises(ValueError, match="at least 10"):
        estimate_up_axis(random_scene(3, 0))
