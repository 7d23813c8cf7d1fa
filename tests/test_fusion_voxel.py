"""Voxel step primitives against np.unique references."""

from __future__ import annotations

import numpy as np
import pytest

from rf.voxel import VoxelGridError, first_per_key, voxel_first, voxel_keys, voxel_mean


@pytest.mark.parametrize("high", [1000, 2**40, 2**62])  # the last one is too wide to pack with positions
def test_first_per_key_equals_np_unique_return_index(high: int) -> None:
    rng = np.random.default_rng(0)
    keys = rng.integers(0, high, 300)
    keys = np.repeat(keys, rng.integers(1, 4, 300))  # runs of repeats
    keys = np.concatenate([keys, keys[rng.permutation(keys.shape[0])[:200]]])  # and scattered repeats
    _, expected = np.unique(keys, return_index=True)
    assert np.array_equal(first_per_key(keys), expected)
    assert np.array_equal(voxel_first(keys), expected)


def test_voxel_keys_are_world_aligned_and_match_floor() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(-3.0, 3.0, (5000, 3)).astype(np.float32)
    for v in (0.01, 0.25):
        keys = voxel_keys(p, v)
        _, ours = np.unique(keys, return_inverse=True)
        _, ref = np.unique(np.floor(p.astype(np.float64) / v).astype(np.int64), axis=0, return_inverse=True)
        # Same partition of the points (labels may differ): equal keys exactly where equal cells.
        assert len(np.unique(ours)) == len(np.unique(ref))
        pairs = np.unique(np.stack([ours.ravel(), ref.ravel()], 1), axis=0)
        assert len(pairs) == len(np.unique(ref))
    # Shifting the cloud by whole voxels does not change which points share a voxel.
    assert np.array_equal(voxel_first(voxel_keys(p, 0.25)), voxel_first(voxel_keys(p + np.float32(0.5), 0.25)))
    with pytest.raises(VoxelGridError):
        voxel_keys(p[:, :2], 0.1)
    with pytest.raises(VoxelGridError, match="64 bits"):
        voxel_keys(np.array([[0, 0, 0], [1e6, 0, 0]], np.float32), 0.001)


def test_voxel_mean_equals_a_bincount_reference() -> None:
    rng = np.random.default_rng(2)
    keys = np.repeat(rng.integers(0, 50, 400), rng.integers(1, 5, 400))  # runs of equal keys
    values = rng.normal(size=(keys.shape[0], 4)).astype(np.float32)
    uniq, inverse = np.unique(keys, return_inverse=True)
    expected = np.stack([np.bincount(inverse, values[:, c]) for c in range(4)], 1) / np.bincount(inverse)[:, None]
    assert np.allclose(voxel_mean(keys, values), expected, atol=1e-5)
    assert voxel_mean(keys[:0], values[:0]).shape == (0, 4)
