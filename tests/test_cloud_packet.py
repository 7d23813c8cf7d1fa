"""The live-cloud wire format: quantisation error, budgets that keep the newest frame, bad messages."""

from __future__ import annotations

import numpy as np
import pytest

from rf.fusion.cloud_packet import HEADER, decode_cloud, encode_cloud, select_points


def test_round_trip_within_the_quantisation_step() -> None:
    rng = np.random.default_rng(0)
    points = (rng.uniform(-1.2, 1.3, (5000, 3)) + [4.0, -2.0, 0.5]).astype(np.float32)
    colors = rng.integers(0, 256, (5000, 3), dtype=np.uint8)
    message = encode_cloud(points, colors, 12.5, 7)
    assert len(message) == HEADER.size + 9 * len(points)
    back, back_colors, stamp_s, seq = decode_cloud(message)
    step = (points.max(0) - points.min(0)).max() / 65534
    assert np.abs(back - points).max() <= 0.5 * step + 1e-6
    assert np.array_equal(back_colors, colors) and stamp_s == 12.5 and seq == 7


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


@pytest.mark.parametrize("mangle", ["short", "magic", "length"])
def test_bad_messages_are_refused(mangle: str) -> None:
    message = encode_cloud(np.ones((4, 3), np.float32), np.zeros((4, 3), np.uint8), 0.0, 0)
    bad = {"short": message[:10], "magic": b"XXXX" + message[4:], "length": message[:-1]}[mangle]
    with pytest.raises(ValueError):
        decode_cloud(bad)
