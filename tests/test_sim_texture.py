"""The compiled texture lookup: equal to a numpy evaluation of the tables; works without a disk cache."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from rf.sim.geometry import build_geometry
from rf.sim.maze import load_maze
from rf.sim.texture import SurfaceTexture, _cell_noise

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def geometry():
    return build_geometry(load_maze())


def _numpy_noise(salt: np.ndarray, cu: np.ndarray, cv: np.ndarray) -> np.ndarray:
    """The grain's hash run by the interpreter over int64 arrays (numpy wraps like numba): the
    compiled kernel must agree with its own source; what the hash is worth is tested below."""
    with np.errstate(over="ignore"):
        return _cell_noise.py_func(salt, cu, cv)


def _numpy_rgb(texture: SurfaceTexture, surface: np.ndarray, u_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
    """The lookup written as plain numpy gathers over the same tables (float32 bins, floor, clip),
    times the grain."""
    table_u, table_v, n_bins, lut, bins_per_m, bin_offset, grain_bins, grain_amp = texture.tables
    s = surface.astype(np.int64)
    row = s * n_bins
    fu = u_m.astype(np.float32) * bins_per_m + bin_offset
    fv = v_m.astype(np.float32) * bins_per_m + bin_offset
    bu, bv = fu.astype(np.int64), fv.astype(np.int64)
    code = np.take(table_u, row + bu, mode="clip").astype(np.int64) | np.take(table_v, row + bv, mode="clip")
    fine = _numpy_noise(2 * s, (fu / grain_bins).astype(np.int64), (fv / grain_bins).astype(np.int64))
    coarse = _numpy_noise(2 * s + 1, (fu / (4.0 * grain_bins)).astype(np.int64), (fv / (4.0 * grain_bins)).astype(np.int64))
    factor = 1.0 + grain_amp * (fine + coarse - 1.0)
    return np.minimum(255, (lut[code] * factor[:, None] + 0.5).astype(np.int64)).astype(np.uint8)


@pytest.mark.parametrize("grain_amp", [0.0, 0.2])  # the shipped maze's (none) and the stereo camera's
def test_compiled_texture_equals_numpy_on_random_surface_points(geometry, grain_amp):
    maze = load_maze()
    texture = SurfaceTexture(build_geometry(maze.model_copy(
        update={"texture": maze.texture.model_copy(update={"grain_amp": grain_amp})})))
    assert texture.tables[-1] == grain_amp
    rng = np.random.default_rng(3)
    ids = np.flatnonzero(geometry.visible)
    s = rng.choice(ids, 50_000)  # (N,)
    u = rng.uniform(geometry.u_range[s, 0], geometry.u_range[s, 1])
    v = rng.uniform(geometry.v_range[s, 0], geometry.v_range[s, 1])
    got = texture.rgb(s, u, v)
    np.testing.assert_array_equal(got, _numpy_rgb(texture, s, u, v))
    assert len(np.unique(got, axis=0)) > 50
    out = np.empty_like(got)
    assert texture.rgb(s, u, v, out=out) is out and np.array_equal(out, got)


def test_grain_noise_is_uniform_and_uncorrelated_between_cells():
    """The grain's cell hash (compiled): values in [0, 1), evenly spread, each cell independent of
    its neighbours and of the other scale's salt — a stereo matcher needs texture that does not repeat."""
    cu, cv = np.meshgrid(np.arange(-150, 150), np.arange(-150, 150))
    noise = np.array([[_cell_noise(4, u, v) for u, v in zip(row_u, row_v)] for row_u, row_v in zip(cu, cv)])
    assert noise.min() >= 0.0 and noise.max() < 1.0
    counts = np.histogram(noise, bins=10, range=(0.0, 1.0))[0]
    assert np.all(np.abs(counts / noise.size - 0.1) < 0.01), counts  # 90 000 cells: σ ≈ 0.001
    for shifted in (noise[:, 1:], noise[1:, :]):  # the right-hand and the upper neighbour
        assert abs(np.corrcoef(noise[:shifted.shape[0], :shifted.shape[1]].ravel(), shifted.ravel())[0, 1]) < 0.02
    other_salt = np.array([_cell_noise(5, u, v) for u, v in zip(cu[0], cv[0])])
    assert abs(np.corrcoef(noise[0], other_salt)[0, 1]) < 0.2  # 300 cells: σ ≈ 0.06


def test_grain_varies_brightness_cell_by_cell_within_a_tile(geometry):
    """With grain (the sim's stereo camera's): colours vary inside one floor tile, 1 cm cell by
    cell, around the tile's own colour; the shipped maze has none: the plain tile."""
    maze = load_maze()
    grained = maze.model_copy(update={"texture": maze.texture.model_copy(update={"grain_amp": 0.2})})
    texture = SurfaceTexture(build_geometry(grained))
    assert texture.tables[-1] == 0.2
    floor = np.flatnonzero(texture.is_floor)[0]
    u = np.linspace(0.2605, 0.4795, 200)  # inside one 0.25 m tile, clear of its 18 mm grid lines
    grey = texture.rgb(np.full(200, floor), u, np.full(200, 0.33)).astype(float).mean(axis=1)
    steps = np.flatnonzero(np.diff(grey) != 0)
    assert len(steps) >= 10  # ~20 fine cells along 0.2 m
    assert np.min(np.diff(u[steps])) >= 0.009  # no finer than the 1 cm cells
    plain = SurfaceTexture(geometry)  # the shipped maze
    assert plain.tables[-1] == 0.0
    flat = plain.rgb(np.full(200, floor), u, np.full(200, 0.33))
    assert len(np.unique(flat, axis=0)) == 1
    assert abs(grey.mean() - flat.astype(float).mean()) < 0.1 * flat.astype(float).mean()


def test_texture_rejects_mismatched_shapes(geometry):
    texture = SurfaceTexture(geometry)
    with pytest.raises(ValueError, match="surface_id, u_m, v_m"):
        texture.rgb(np.zeros(3, int), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="out must be"):
        texture.rgb(np.zeros(3, int), np.zeros(3), np.zeros(3), out=np.empty((2, 3), np.uint8))


def test_kernels_compile_without_a_writable_cache(tmp_path):
    """No writable cache place (numba would raise at import): compiled in memory, frames still right."""
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    env = {
        **os.environ,
        "NUMBA_CACHE_LOCATOR_CLASSES": "UserWideCacheLocator",  # the in-tree __pycache__ is not offered
        "XDG_CACHE_HOME": str(not_a_dir),  # ... and the user-wide cache cannot be created
    }
    env.pop("NUMBA_CACHE_DIR", None)
    probe = (
        "from rf.frames import camera_mount, se2_to_se3\n"
        "from rf.sim.camera import SimCamera\n"
        "from rf.sim.config import SimCameraConfig\n"
        "from rf.sim.geometry import build_geometry\n"
        "from rf.sim.maze import load_maze\n"
        "from rf.sim.texture import SurfaceTexture\n"
        "g = build_geometry(load_maze())\n"
        "cam = SimCamera(g, SurfaceTexture(g), SimCameraConfig(width=64, height=36).intrinsics())\n"
        "view = cam.render(se2_to_se3(-1.5, 0.7, 0.0) @ camera_mount(0.08, 0.0, 0.16))\n"
        "print((view.depth_m > 0).mean())\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", probe], check=False, cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    assert "numba cache unavailable" in run.stderr
    assert float(run.stdout) > 0.5
