"""The SPZ v3 writer: read back by the project's reader within the format's quantisation, and
byte-for-byte what Niantic's own writer made of the real fixture."""

from __future__ import annotations

import gzip
import pathlib
import struct

import numpy as np
import pytest

from rf.scene.gaussians import GaussianScene
from rf.scene.spz import COLOR_SCALE, read_spz
from rf.scene.spz_writer import encode_spz
from rf.scene.synthetic import random_scene


def round_trip(scene: GaussianScene, tmp_path: pathlib.Path) -> GaussianScene:
    path = tmp_path / "scene.spz"
    path.write_bytes(encode_spz(scene))
    return read_spz(path)


def test_reencoding_niantics_fixture_gives_the_same_bytes(fixtures_dir: pathlib.Path) -> None:
    original = (fixtures_dir / "splats" / "train-3.spz").read_bytes()
    payload = gzip.decompress(original)
    frac_bits = struct.unpack_from("<IIIBBBB", payload)[4]
    mine = gzip.decompress(encode_spz(read_spz(fixtures_dir / "splats" / "train-3.spz"), fractional_bits=frac_bits))
    assert mine == payload


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_round_trip_within_quantisation(tmp_path: pathlib.Path, degree: int) -> None:
    scene = random_scene(5000, degree, seed=degree, extent_m=8.0)
    back = round_trip(scene, tmp_path)
    assert back.count == scene.count and back.sh_degree == degree
    assert np.abs(back.means - scene.means).max() <= 0.5 / 4096 + 1e-6  # 12 fractional bits
    assert np.abs(back.opacities - scene.opacities).max() <= 0.5 / 255 + 1e-6
    dc = np.clip(scene.sh_dc, -0.5 / COLOR_SCALE, 0.5 / COLOR_SCALE)  # what a u8 colour can hold
    assert np.abs(back.sh_dc - dc).max() <= 0.5 / (255 * COLOR_SCALE) + 1e-5
    assert np.abs(back.log_scales - np.clip(scene.log_scales, -10.0, 10.0 - 1 / 16)).max() <= 0.5 / 16 + 1e-6
    q0, q1 = scene.unit_quats_wxyz, back.unit_quats_wxyz
    angle = 2 * np.arccos(np.clip(np.abs(np.sum(q0 * q1, axis=1)), 0, 1))
    assert np.degrees(angle).max() < 0.5  # 9 bits on each of the smallest three
    rest = np.clip(scene.sh_rest, -1.0, 127 / 128)
    if degree:
        assert np.abs(back.sh_rest[:, :3] - rest[:, :3]).max() <= 4 / 128 + 1 / 256 + 1e-6  # 5-bit buckets
    if degree > 1:
        assert np.abs(back.sh_rest[:, 3:] - rest[:, 3:]).max() <= 8 / 128 + 1 / 256 + 1e-6  # 4-bit buckets


def test_axes_survive_the_rub_storage(tmp_path: pathlib.Path) -> None:
    """A Gaussian stretched along world x at z = 1 m stays so (no axis left flipped)."""
    scene = GaussianScene(
        means=np.array([[0.5, -0.25, 1.0]], np.float32),
        log_scales=np.log(np.array([[0.2, 0.01, 0.01]], np.float32)),
        quats_wxyz=np.array([[np.cos(0.3), 0.0, 0.0, np.sin(0.3)]], np.float32),  # 0.6 rad about z
        opacity_logits=np.zeros(1, np.float32),
        sh_dc=np.zeros((1, 3), np.float32),
        sh_rest=np.array([[[0.5, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 0.25]]], np.float32),
    )
    back = round_trip(scene, tmp_path)
    np.testing.assert_allclose(back.means, scene.means, atol=1e-3)
    np.testing.assert_allclose(np.abs(back.unit_quats_wxyz @ scene.unit_quats_wxyz[0]), 1.0, atol=1e-4)
    np.testing.assert_allclose(back.sh_rest, scene.sh_rest, atol=0.04)


def test_positions_beyond_the_fixed_point_range_are_refused() -> None:
    scene = random_scene(3, 0)
    scene.means[0] = (3000.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="24-bit"):
        encode_spz(scene)


def test_sh3_scene_is_about_a_quarter_of_its_ply() -> None:
    """The served form's point: 65 bytes a Gaussian before gzip (INRIA PLY: 248)."""
    scene = random_scene(20000, 3, seed=4)
    per_gaussian = len(encode_spz(scene)) / scene.count
    assert per_gaussian < 65
