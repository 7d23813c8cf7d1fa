"""Change highlighting: live points the splat map does not explain light up; the unchanged maze does not.

Ground truth from the simulator: a point lies on an extra box (in the world, not in the splats).
"""

from __future__ import annotations

import numpy as np
import pytest

from localise_support import SMALL_CAMERA, maze_target
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.fusion.live_cloud import HIGHLIGHT_RGB
from rf.localise import ChangeConfig, ChangeMarker
from rf.localise.evaluate import MOUNT, fused_frames
from rf.sim.config import SimLinkConfig
from rf.sim.maze import SimConfigError
from rf.sim.world import SimWorld

CHAIR = {"name": "chair", "min_xy": [-0.33, -0.15], "max_xy": [-0.13, 0.15], "height_m": 0.45}


def _clouds(sim: SimLinkConfig, seconds: float, turn_rps: float = 0.0):
    """Fused clouds (true poses: this is about the map, not the localiser) with their world."""
    world = SimWorld(sim, MOUNT)
    poses = PoseBuffer()
    pipeline = FusionPipeline(FusionConfig(max_points=60_000), MOUNT, world.T_world_odom, poses)
    world.command(0.0, turn_rps)
    return world, [cloud for _, cloud in fused_frames(world, poses, pipeline, seconds)]


def test_extra_box_lights_up_and_the_maze_does_not() -> None:
    # Standing in the west passage's mouth looking south at the chair, 0.6 m away.
    sim = SimLinkConfig(start_pose={"x_m": -0.23, "y_m": 0.75, "yaw_rad": -np.pi / 2}, extra_boxes=[CHAIR],
                        camera={**SMALL_CAMERA, "dropout_fraction": 0.02})
    world, clouds = _clouds(sim, 2.0)
    marker = ChangeMarker(maze_target(), ChangeConfig())
    scene_geometry_distance = SimWorld(sim.model_copy(update={"extra_boxes": []}), MOUNT).geometry.distance_to_surfaces
    ungrown = ChangeMarker(maze_target(), ChangeConfig(grow_fraction=1.0))
    tp = fp = fn = unexplained = found = unchanged = foot = foot_found = foot_found_ungrown = 0
    for cloud in clouds:
        new = marker.new_mask(cloud.points_world)
        on_box = world.on_extra_box(cloud.points_world)
        # The box's foot: 2-5 cm up its sides, within the threshold of the floor's splats.
        on_foot = on_box & (cloud.points_world[:, 2] > 0.02) & (cloud.points_world[:, 2] < 0.05)
        foot += int(on_foot.sum())
        foot_found += int(np.sum(new & on_foot))
        foot_found_ungrown += int(np.sum(ungrown.new_mask(cloud.points_world) & on_foot))
        tp += int(np.sum(new & on_box))
        fp += int(np.sum(new & ~on_box))
        fn += int(np.sum(~new & on_box))
        unchanged += int(np.sum(~on_box))
        # Box points farther than the threshold from every splat surface: what the map cannot explain.
        far = on_box & (scene_geometry_distance(cloud.points_world) > 0.06)
        unexplained += int(far.sum())
        found += int(np.sum(new & far))
    assert tp + fn > 2000  # the chair is in view
    assert found / unexplained >= 0.95
    assert tp / (tp + fn) >= 0.9  # all box points, the ones within 5 cm of the floor included
    assert foot > 200
    assert foot_found / foot >= 0.8  # grown from the box above it
    assert foot_found_ungrown / foot <= 0.3  # without growing, the floor's splats explain it
    assert tp / (tp + fp) >= 0.98
    assert fp / unchanged <= 0.01


@pytest.mark.parametrize("camera, seconds", [(SMALL_CAMERA, 7.0), ({"width": 1280, "height": 720, "rate_hz": 10}, 2.0)],
                         ids=["320x180 full turn", "720p"])
def test_unchanged_maze_with_noisy_depth_stays_dark(camera: dict, seconds: float) -> None:
    """Turning on the spot with depth noise and dropout: speckle must not light up. At 720p the
    far-range noise past the growing threshold forms a connected carpet, which growing from
    speckle (or growing on from grown points) would light."""
    sim = SimLinkConfig(camera={**camera, "depth_noise_m_at_1m": 0.004, "dropout_fraction": 0.05})
    _, clouds = _clouds(sim, seconds, turn_rps=1.0)
    marker = ChangeMarker(maze_target(), ChangeConfig())
    new = sum(int(marker.new_mask(c.points_world).sum()) for c in clouds)
    total = sum(len(c) for c in clouds)
    assert total > 100_000
    assert new / total <= 0.01


def test_speckle_filter_drops_isolated_points() -> None:
    target = maze_target()
    rng = np.random.default_rng(0)
    # 20 points 5 cm apart in mid-air over the passage (0.3 m above the walls, far from every splat).
    isolated = np.c_[np.linspace(-0.95, 0.0, 20), np.zeros(20), np.full(20, 0.7)]
    cluster = np.array([-0.5, 0.5, 0.7]) + rng.normal(0, 0.005, (50, 3))  # a 1 cm blob: something real
    points = np.concatenate([isolated, cluster])
    mask = ChangeMarker(target, ChangeConfig()).new_mask(points)
    assert mask[20:].all()
    assert mask[:20].sum() <= 2
    assert ChangeMarker(target, ChangeConfig(min_neighbours=0)).new_mask(points)[:20].all()


def test_highlight_colour_only_with_the_layer_on() -> None:
    sim = SimLinkConfig(start_pose={"x_m": -0.23, "y_m": 0.75, "yaw_rad": -np.pi / 2}, extra_boxes=[CHAIR], camera=SMALL_CAMERA)
    _, clouds = _clouds(sim, 0.3)
    marked = ChangeMarker(maze_target(), ChangeConfig()).mark(clouds[-1])
    assert marked.new_mask.any() and not marked.new_mask.all()
    shown = marked.display_colors(True)
    assert (shown[marked.new_mask] == HIGHLIGHT_RGB).all()
    np.testing.assert_array_equal(shown[~marked.new_mask], marked.colors[~marked.new_mask])
    assert marked.display_colors(False) is marked.colors


def test_moved_box_moves_in_the_world_at_its_time() -> None:
    crate = {"name": "crate", "min_xy": [0.35, -1.05], "max_xy": [0.65, -0.85], "height_m": 0.3,
             "move_at_s": 0.5, "move_to_min_xy": [0.35, -0.45]}
    world = SimWorld(SimLinkConfig(camera={"enabled": False}, extra_boxes=[crate]), MOUNT)
    probe = np.array([[0.5, -0.95, 0.3], [0.5, -0.35, 0.3]])  # top centre before, after
    assert world.on_extra_box(probe).tolist() == [True, False]
    world.step(0.6)
    assert world.on_extra_box(probe).tolist() == [False, True]
    assert world.geometry.circle_clearance(0.5, -0.35, 0.05) < 0  # the robot would bump into it there


def test_extra_box_config_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="move_at_s and move_to_min_xy together"):
        SimLinkConfig(extra_boxes=[{**CHAIR, "move_at_s": 3.0}])
    with pytest.raises(SimConfigError, match="extra_boxes.*outside"):
        SimWorld(SimLinkConfig(camera={"enabled": False}, extra_boxes=[{**CHAIR, "min_xy": [1.7, 0], "max_xy": [2.5, 0.5]}]), MOUNT)


def test_growing_reaches_threshold_m_from_a_seed_not_only_the_cluster_radius() -> None:
    """A box's foot: points 2-5 cm off the wall (past grow_fraction × threshold_m, not seeds) light
    up when within threshold_m (5 cm) of an object's seeds, also beyond cluster_radius_m (3 cm)."""
    from test_localise_gates import target as room_target  # walls at x = ±1 m: known distances

    cfg = ChangeConfig()
    assert cfg.cluster_radius_m < 0.042 < cfg.threshold_m
    ys, zs = np.meshgrid(np.arange(0.0, 0.095, 0.01), np.arange(0.20, 0.255, 0.01))
    seeds = np.c_[np.full(ys.size, 0.94), ys.ravel(), zs.ravel()]  # 60 points 6 cm off the wall x = 1
    loose = np.array([
        [0.97, 0.12, 0.22],  # 3 cm off the wall, 4.2 cm from the nearest seed: joins
        [0.97, 0.17, 0.22],  # 3 cm off the wall, 8.5 cm from the seeds: stays dark
        [0.99, 0.11, 0.22],  # 1 cm off the wall (within grow_fraction × threshold_m): stays dark
    ])
    target = room_target()
    d = target.distance_m(np.concatenate([seeds, loose]))
    assert d[:60].min() > cfg.threshold_m and 0.02 < d[60] < cfg.threshold_m and d[62] < 0.02
    mask = ChangeMarker(target, cfg).new_mask(np.concatenate([seeds, loose]))
    assert mask[:60].all()
    assert mask[60:].tolist() == [True, False, False]
