"""PoseBuffer: interpolation at, between and outside samples; out-of-order input; waiting; threads."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import viser.transforms as vtf

from rf.frames import se2_to_se3, yaw_of
from rf.fusion import FusionConfig, FusionInputError, PoseBuffer, PoseUnavailable
from rf.fusion.pose_buffer import interpolate_se3
from rf.links.base import Odometry


def odom(t: float, x: float, y: float, yaw: float) -> Odometry:
    return Odometry(t, se2_to_se3(x, y, yaw))


def test_at_samples_returns_them_exactly() -> None:
    buf = PoseBuffer()
    buf.add(odom(10.0, 1.0, 2.0, 0.3))
    buf.add(odom(10.1, 1.5, 2.0, 0.4))
    T = buf.pose_at(10.1)
    assert np.allclose(T.translation(), [1.5, 2.0, 0.0])
    assert yaw_of(T) == pytest.approx(0.4)
    assert yaw_of(buf.pose_at(10.0)) == pytest.approx(0.3)


def test_between_samples_linear_position_and_yaw() -> None:
    buf = PoseBuffer()
    buf.add(odom(0.0, 0.0, 0.0, 0.0))
    buf.add(odom(1.0, 1.0, -2.0, 1.0))
    T = buf.pose_at(0.25)
    assert np.allclose(T.translation(), [0.25, -0.5, 0.0])
    assert yaw_of(T) == pytest.approx(0.25)  # slerp about a fixed axis is linear in angle


def test_yaw_wraparound_takes_the_short_way() -> None:
    buf = PoseBuffer()
    buf.add(odom(0.0, 0.0, 0.0, math.pi - 0.1))
    buf.add(odom(1.0, 0.0, 0.0, -math.pi + 0.1))  # 0.2 rad further counter-clockwise, not 2π − 0.2 back
    assert abs(yaw_of(buf.pose_at(0.5))) == pytest.approx(math.pi, abs=1e-9)
    assert yaw_of(buf.pose_at(0.25)) == pytest.approx(math.pi - 0.05)
    assert yaw_of(buf.pose_at(0.75)) == pytest.approx(-math.pi + 0.05)


def test_slerp_matches_constant_angular_velocity_about_a_tilted_axis() -> None:
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R0 = vtf.SO3.from_rpy_radians(0.2, -0.4, 1.0)
    R1 = R0 @ vtf.SO3.exp(axis * 2.5)  # 2.5 rad about `axis`
    for alpha in (0.0, 0.1, 0.5, 0.9, 1.0):
        expected = (R0 @ vtf.SO3.exp(axis * 2.5 * alpha)).as_matrix()
        got = interpolate_se3(vtf.SE3.from_rotation(R0), vtf.SE3.from_rotation(R1), alpha).rotation().as_matrix()
        assert np.allclose(got, expected, atol=1e-9)
    # q and −q are the same rotation: the interpolation must not go the long way round.
    T_neg = vtf.SE3.from_rotation(vtf.SO3(-R1.wxyz))
    got = interpolate_se3(vtf.SE3.from_rotation(R0), T_neg, 0.5).rotation().as_matrix()
    assert np.allclose(got, (R0 @ vtf.SO3.exp(axis * 1.25)).as_matrix(), atol=1e-9)


def test_outside_samples_raise_with_reasons() -> None:
    buf = PoseBuffer(history_s=5.0)
    with pytest.raises(PoseUnavailable) as e:
        buf.pose_at(1.0)
    assert e.value.reason == "empty"
    for k in range(11):
        buf.add(odom(100.0 + 0.1 * k, 0.1 * k, 0.0, 0.0))
    with pytest.raises(PoseUnavailable) as e:
        buf.pose_at(99.9)
    assert e.value.reason == "too_old"
    with pytest.raises(PoseUnavailable) as e:
        buf.pose_at(101.05)
    assert e.value.reason == "not_yet"
    assert buf.latest().stamp_s == pytest.approx(101.0)


def test_history_is_bounded_and_gaps_are_not_interpolated() -> None:
    buf = PoseBuffer(history_s=1.0, max_gap_s=0.5)
    for k in range(50):
        buf.add(odom(0.1 * k, 0.0, 0.0, 0.0))
    oldest, newest = buf.span_s()
    assert newest == pytest.approx(4.9) and oldest >= newest - 1.0 - 1e-9
    with pytest.raises(PoseUnavailable) as e:
        buf.pose_at(3.0)
    assert e.value.reason == "too_old"
    buf.add(odom(6.0, 1.0, 0.0, 0.0))  # odometry was silent for 1.1 s
    with pytest.raises(PoseUnavailable) as e:
        buf.pose_at(5.5)
    assert e.value.reason == "gap"


def test_gap_longer_than_max_gap_but_inside_the_history_is_not_interpolated() -> None:
    """Gap 0.75 s: above max_gap_s (0.5) and well below history_s (10), so the limits cannot be confused."""
    buf = PoseBuffer(history_s=10.0, max_gap_s=0.5)
    buf.add(odom(1.0, 0.0, 0.0, 0.0))
    buf.add(odom(1.5, 0.5, 0.0, 0.0))  # a gap of exactly max_gap_s is still interpolated
    buf.add(odom(2.25, 1.25, 0.0, 0.0))
    assert buf.pose_at(1.25).translation()[0] == pytest.approx(0.25)
    for t in (1.5001, 1.875, 2.2499):
        with pytest.raises(PoseUnavailable) as e:
            buf.pose_at(t)
        assert e.value.reason == "gap" and "0.750 s gap" in str(e.value)
    for t in (1.5, 2.25):  # the samples on either side are still exact
        assert buf.pose_at(t).translation()[0] == pytest.approx(t - 1.0)
    assert buf.span_s() == (1.0, 2.25)  # nothing was trimmed: the history is not what refused


def test_out_of_order_samples_are_inserted_in_place() -> None:
    buf = PoseBuffer()
    buf.add(odom(2.0, 2.0, 0.0, 0.0))
    buf.add(odom(0.0, 0.0, 0.0, 0.0))  # late arrival
    buf.add(odom(1.0, 10.0, 0.0, 0.0))  # late, and in between
    assert buf.pose_at(0.5).translation()[0] == pytest.approx(5.0)
    assert buf.pose_at(1.5).translation()[0] == pytest.approx(6.0)
    buf.add(odom(1.0, 1.0, 0.0, 0.0))  # same stamp again: replaces
    assert buf.pose_at(0.5).translation()[0] == pytest.approx(0.5)
    assert len(buf) == 3
    assert buf.latest().stamp_s == 2.0


def test_from_config_takes_history_and_gap() -> None:
    buf = PoseBuffer.from_config(FusionConfig(pose_buffer_s=2.0, pose_max_gap_s=0.25))
    assert (buf.history_s, buf.max_gap_s) == (2.0, 0.25)


def test_bad_input_is_refused() -> None:
    buf = PoseBuffer()
    with pytest.raises(FusionInputError, match="stamp"):
        buf.add(odom(float("nan"), 0.0, 0.0, 0.0))
    with pytest.raises(FusionInputError, match="SE3"):
        buf.add(Odometry(1.0, np.eye(4)))  # type: ignore[arg-type]
    assert len(buf) == 0
    with pytest.raises(FusionInputError):
        PoseBuffer(history_s=0.0)


def test_wait_until_covered_wakes_on_add_and_times_out() -> None:
    buf = PoseBuffer(max_gap_s=5.0)
    buf.add(odom(1.0, 0.0, 0.0, 0.0))
    assert buf.wait_until_covered(0.5, timeout_s=0.0)  # already covered
    assert not buf.wait_until_covered(2.0, timeout_s=0.05)

    def late_odometry() -> None:
        time.sleep(0.05)
        buf.add(odom(2.5, 1.0, 0.0, 0.0))

    threading.Thread(target=late_odometry).start()
    t0 = time.monotonic()
    assert buf.wait_until_covered(2.0, timeout_s=5.0)
    assert time.monotonic() - t0 < 4.0  # woken by the add, not by the timeout
    assert buf.pose_at(2.0).translation()[0] == pytest.approx(2.0 / 3.0)


def test_concurrent_adds_and_queries_stay_consistent() -> None:
    buf = PoseBuffer(history_s=1000.0)
    errors: list[BaseException] = []

    def writer(offset: int) -> None:
        for k in range(offset, 2000, 4):  # four writers interleave stamps, out of order overall
            buf.add(odom(0.01 * k, 0.01 * k, 0.0, 0.0))

    def reader() -> None:
        for _ in range(2000):
            try:
                T = buf.pose_at(5.0)
                # x = t on every sample, so any interpolation between any two samples gives 5.0
                assert T.translation()[0] == pytest.approx(5.0)
            except PoseUnavailable:
                pass
            except BaseException as e:  # noqa: BLE001 - collected for the main thread
                errors.append(e)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)] + [threading.Thread(target=reader)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert len(buf) == 2000
    assert buf.span_s() == (0.0, pytest.approx(19.99))
