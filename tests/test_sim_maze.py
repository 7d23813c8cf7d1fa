"""The maze config (paper dimensions, validation) and its 3DGS scene."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from rf.frames import camera_mount, se2_to_se3
from rf.scene.io import load_scene
from rf.sim.camera import SimCamera
from rf.sim.config import SimCameraConfig, SimLinkConfig
from rf.sim.geometry import build_geometry
from rf import config_files
from rf.sim.maze import SimConfigError, load_maze
from rf.sim.maze_scene import build_maze_scene
from rf.sim.texture import SurfaceTexture


@pytest.fixture(scope="module")
def maze():
    return load_maze()


@pytest.fixture(scope="module")
def scene(maze):
    return build_maze_scene(maze)  # the default: 200k Gaussians


def _boxes(maze, kind):
    return [b for b in maze.boxes if b.kind == kind]


def test_maze_matches_the_paper(maze):
    walls = _boxes(maze, "wall")
    east = min(b.min_xy[0] for b in walls if b.name.startswith("wall_east"))
    west = max(b.max_xy[0] for b in walls if b.name.startswith("wall_west"))
    north = min(b.min_xy[1] for b in walls if b.name.startswith("wall_north"))
    south = max(b.max_xy[1] for b in walls if b.name.startswith("wall_south"))
    assert (east - west, north - south) == pytest.approx((2.2, 2.2))
    assert (east + west, north + south) == pytest.approx((0.0, 0.0))  # origin at the maze centre
    obstacles = sorted(_boxes(maze, "obstacle"), key=lambda b: b.min_xy[0])
    assert len(obstacles) == 3
    for b in obstacles:
        size = sorted((b.max_xy[0] - b.min_xy[0], b.max_xy[1] - b.min_xy[1]))
        assert size == pytest.approx([0.15, 0.6])
    passages = [obstacles[i + 1].min_xy[0] - obstacles[i].max_xy[0] for i in range(2)]
    assert passages == pytest.approx([0.875, 0.875])
    assert (maze.room.size_x_m, maze.room.size_y_m, maze.room.height_m) == (3.7, 3.7, 1.5)
    # Four entrances: gaps along the east and west walls, mirror-symmetric about both axes.
    gaps = []
    for side in (1, -1):
        segs = sorted((b.min_xy[1], b.max_xy[1]) for b in walls if side * b.min_xy[0] > 1.0 and b.max_xy[1] - b.min_xy[1] < 2)
        gaps += [(side, lo[1], hi[0]) for lo, hi in zip(segs, segs[1:]) if hi[0] - lo[1] > 1e-9]
    assert len(gaps) == 4
    widths = {round(hi - lo, 6) for _, lo, hi in gaps}
    assert len(widths) == 1 and widths.pop() > 2 * 0.105
    centres = {(side, round((lo + hi) / 2, 6)) for side, lo, hi in gaps}
    assert centres == {(s, c) for s, _, _ in gaps for c in (0.7, -0.7)}
    assert set(maze.routes) == {"A", "B", "C", "D"}
    assert all([g.name for g in r.goals] == ["T1", "T2", "T3"] for r in maze.routes.values())


def test_route_legs_are_free_of_geometry(maze):
    """Every leg of every route is drivable: the robot's disc clears the boxes along it."""
    g = build_geometry(maze)
    for route in maze.routes.values():
        poses = [route.start, *route.goals]
        for a, b in zip(poses, poses[1:]):
            for f in np.linspace(0, 1, 60):
                x, y = a.x_m + f * (b.x_m - a.x_m), a.y_m + f * (b.y_m - a.y_m)
                assert g.circle_clearance(x, y, 0.105) > 0.02


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda d: d["boxes"][0].update(min_xy=[1.0, 1.1], max_xy=[0.5, 1.15]), "must be below"),
        (lambda d: d["boxes"][0].update(colour=[1, 0, 0]), "colour"),
        (lambda d: d["routes"]["A"]["start"].update(x_m=9.0), "outside the room"),
        (lambda d: d["boxes"][1].update(name="wall_north"), "unique"),
        (lambda d: d["boxes"][0].update(height_m=3.0), "taller than the room"),
    ],
)
def test_bad_maze_files_are_rejected_with_a_reason(tmp_path, edit, needle):
    raw = yaml.safe_load(config_files.packaged(config_files.DEFAULT_MAZE).read_text())
    edit(raw)
    path = tmp_path / "maze.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(SimConfigError, match=needle):
        load_maze(path)


def test_missing_or_broken_maze_file(tmp_path):
    with pytest.raises(SimConfigError, match="cannot read"):
        load_maze(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("room: [unclosed")
    with pytest.raises(SimConfigError, match="not valid YAML"):
        load_maze(tmp_path / "bad.yaml")
    with pytest.raises(SimConfigError, match="not found"):
        SimLinkConfig(maze="nowhere/maze.yaml").maze_path()


def test_scene_defaults_and_determinism(maze, scene):
    assert scene.count >= 200_000
    assert scene.sh_degree == 0
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [-1.85, -1.85, 0.0], atol=1e-6)
    np.testing.assert_allclose(hi, [1.85, 1.85, 1.5], atol=1e-6)
    a = build_maze_scene(maze, 5000, seed=3)
    b = build_maze_scene(maze, 5000, seed=3)
    c = build_maze_scene(maze, 5000, seed=4)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.sh_dc, b.sh_dc)
    assert not np.array_equal(a.means, c.means)
    with pytest.raises(ValueError, match="positive integer"):
        build_maze_scene(maze, 0)


def test_splats_are_flat_discs_on_exposed_surfaces(maze, scene):
    g = build_geometry(maze)
    sample = scene.subset(np.arange(0, scene.count, 20))
    assert g.distance_to_surfaces(sample.means).max() < 1e-5
    on_floor = sample.means[sample.means[:, 2] == 0][:, :2].astype(np.float64)
    boxes = np.array([[*b.min_xy, *b.max_xy] for b in maze.boxes])
    under = (on_floor[:, None, :2] > boxes[None, :, :2] + 1e-4) & (on_floor[:, None, :2] < boxes[None, :, 2:] - 1e-4)
    assert on_floor.shape[0] > 1000 and not under.all(axis=2).any()  # nothing hidden under a box
    scales = sample.scales
    assert np.all(scales[:, 2] < 0.3 * scales[:, 0])  # flat discs: thin along the local z
    # Local z (the disc normal) is a world axis: the surface normal.
    from viser.transforms import SO3

    normals = np.stack([SO3(q).as_matrix()[:, 2] for q in sample.unit_quats_wxyz[:200]])
    assert np.allclose(np.abs(normals).max(axis=1), 1.0, atol=1e-6)
    # Textured, not flat colours: many distinct colours, and every kind of surface is covered.
    assert len(np.unique((sample.rgb * 255).round().astype(int), axis=0)) > 50
    assert scene.means[:, 2].max() == pytest.approx(1.5)  # ceiling
    assert np.any(np.isclose(np.abs(scene.means[:, 0]), 1.85))  # room walls


def test_camera_sees_what_the_splats_show(maze, scene):
    """Depth pixels land near splat centres, and the nearest splat has the pixel's colour."""
    g = build_geometry(maze)
    cam_cfg = SimCameraConfig(width=320, height=180)
    camera = SimCamera(g, SurfaceTexture(g), cam_cfg.intrinsics())
    tree = cKDTree(scene.means)
    colors = (scene.rgb * 255).round().astype(int)
    for x, y, yaw in [(-1.5, 0.7, 0.0), (-0.5, 0.7, -math.pi / 2), (0.5, -0.7, 2.5)]:
        T_world_camera = se2_to_se3(x, y, yaw) @ camera_mount(0.08, 0.0, 0.16)
        view = camera.render(T_world_camera)
        vs, us = np.nonzero(view.depth_m > 0)
        z = view.depth_m[vs, us].astype(np.float64)
        k = camera.camera
        p_cam = np.stack([(us - k.cx) / k.fx * z, (vs - k.cy) / k.fy * z, z], axis=1)
        p_world = T_world_camera.apply(p_cam)
        dist, idx = tree.query(p_world)
        assert np.median(dist) < 0.01
        assert np.percentile(dist, 99) < 0.04
        same = np.abs(colors[idx] - view.color[vs, us].astype(int)).max(axis=1) <= 2
        assert same.mean() > 0.8


def test_exported_ply_reloads_with_same_count_and_bounds(tmp_path, maze):
    from rf.cli import main

    out = tmp_path / "maze.ply"
    assert main(["sim", "export-scene", str(out), "--gaussians", "20000", "--seed", "5"]) == 0
    loaded = load_scene(out)
    built = build_maze_scene(maze, 20000, seed=5)
    assert loaded.count == 20000
    for a, b in zip(loaded.bounds(), built.bounds()):
        np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(loaded.rgb, built.rgb, atol=1e-6)
