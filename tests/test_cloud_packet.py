"""The live-cloud wire format: quantisation error, budgets that keep the newest frame, bad messages."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from rf.fusion.cloud_packet import BYTES_PER_POINT, DEFLATED, HEADER, MAX_POINTS, decode_cloud, encode_cloud, select_points


def test_round_trip_within_the_quantisation_step() -> None:
    rng = np.random.default_rng(0)
    points = (rng.uniform(-1.2, 1.3, (5000, 3)) + [4.0, -2.0, 0.5]).astype(np.float32)
    colors = rng.integers(0, 256, (5000, 3), dtype=np.uint8)
    message = encode_cloud(points, colors, 12.5, 7)
    assert len(message) == HEADER.size + BYTES_PER_POINT * len(points)
    back, back_colors, stamp_s, seq = decode_cloud(message)
    step = (points.max(0) - points.min(0)).max() / 65534
    assert np.abs(back - points).max() <= 0.5 * step + 1e-6
    # RGB565: 5 bits red and blue (error ≤ 4), 6 bits green (≤ 2); black and white exact.
    error = np.abs(back_colors.astype(int) - colors.astype(int))
    assert error[:, [0, 2]].max() <= 4 and error[:, 1].max() <= 2
    assert stamp_s == 12.5 and seq == 7
    ends = encode_cloud(points[:2], np.array([[0, 0, 0], [255, 255, 255]], np.uint8), 0.0, 0)
    assert decode_cloud(ends)[1].tolist() == [[0, 0, 0], [255, 255, 255]]


def test_deltas_wrap_across_the_whole_int16_range() -> None:
    """Two points at the bounding box's opposite corners: their delta (65534 steps) overflows int16."""
    points = np.array([[-1.0, -2.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.0, 0.25]], np.float32)
    back, _, _, _ = decode_cloud(encode_cloud(points, np.zeros((3, 3), np.uint8), 0.0, 0))
    step = 4.0 / 65534
    np.testing.assert_allclose(back, points, atol=0.5 * step + 1e-6)


def test_empty_cloud() -> None:
    back, colors, _, _ = decode_cloud(encode_cloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), 1.0, 1))
    assert back.shape == (0, 3) and colors.shape == (0, 3)


def test_budget_keeps_the_newest_frame_first() -> None:
    age = np.array([0] * 60 + [1] * 40 + [2] * 50, np.uint8)
    assert select_points(age, 150) is None
    keep = select_points(age, 80)
    assert len(keep) == 80 and np.all(age[keep[:60]] == 0) and np.all(age[keep[60:]] > 0)
    only_newest = select_points(age, 30)
    assert len(only_newest) == 30 and np.all(age[only_newest] == 0)
    assert only_newest.max() > 50  # thinned across the whole frame, not its first rows


def test_deflated_messages_decode_to_the_same_cloud_and_bad_ones_are_refused() -> None:
    rng = np.random.default_rng(1)
    # A surface, as a depth camera sees it: neighbours close together, so the deltas deflate.
    u, v = np.meshgrid(np.linspace(0, 1, 100), np.linspace(0, 1, 80))
    points = np.c_[u.ravel(), v.ravel(), 1.0 + 0.002 * rng.standard_normal(u.size)].astype(np.float32)
    colors = np.repeat(rng.integers(0, 256, (1, 3), dtype=np.uint8), u.size, axis=0)
    plain = encode_cloud(points, colors, 3.0, 9)
    deflated = encode_cloud(points, colors, 3.0, 9, deflate_level=1)
    assert HEADER.unpack_from(deflated)[2] & DEFLATED and not HEADER.unpack_from(plain)[2] & DEFLATED
    assert len(deflated) < 0.6 * len(plain)
    for a, b in zip(decode_cloud(plain), decode_cloud(deflated)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="does not inflate"):
        decode_cloud(deflated[:HEADER.size] + b"\xff" * 50)
    with pytest.raises(ValueError, match="bytes of arrays"):
        decode_cloud(deflated[:-8])  # the stream ends early
    bomb = bytearray(deflated)
    struct.pack_into("<I", bomb, 8, MAX_POINTS + 1)
    with pytest.raises(ValueError, match="more than"):
        decode_cloud(bytes(bomb))


@pytest.mark.parametrize("mangle", ["short", "magic", "length"])
def test_bad_messages_are_refused(mangle: str) -> None:
    message = encode_cloud(np.ones((4, 3), np.float32), np.zeros((4, 3), np.uint8), 0.0, 0)
    bad = {"short": message[:10], "magic": b"XXXX" + message[4:], "length": message[:-1]}[mangle]
    with pytest.raises(ValueError):
        decode_cloud(bad)
