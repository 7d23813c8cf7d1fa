"""The uplink's figures (rf.links.uplink.UplinkMeter) and its back-pressure rule (BackPressure),
driven with synthetic clocks: a link that carries only so many frames a second."""

from __future__ import annotations

import pytest

from rf.fusion.pipeline import MAX_BACKLOG_S
from rf.links.rosbridge import RosbridgeLinkConfig
from rf.links.uplink import BackPressure, UplinkMeter


def test_meter_reports_rate_age_and_bytes_over_its_window() -> None:
    meter = UplinkMeter(window_s=2.0)
    for i in range(100):  # 5 s of a 20 Hz camera, 50 kB a frame, each 40 ms old; decode 3 ms
        t = i * 0.05
        meter.received(50_000, now_s=t)
        meter.frame(0.040, now_s=t)
        meter.decoded(0.003, now_s=t)
    status = meter.status("compressedDepth rvl (16UC1)", 0, now_s=4.95)
    assert status.frame_rate_hz == pytest.approx(20.0, rel=0.05)
    assert status.mbps == pytest.approx(50_000 * 20 * 8 / 1e6, rel=0.05)  # 8 Mbit/s
    assert status.frame_age_ms == pytest.approx(40.0)
    assert status.decode_ms == pytest.approx(3.0)
    assert status.transport == "compressedDepth rvl (16UC1)" and status.throttle_ms == 0
    later = meter.status("x", None, now_s=10.0)  # nothing for longer than the window
    assert later.mbps is None and later.frame_rate_hz is None and later.frame_age_ms is None


def simulate(bp: BackPressure, capacity_hz: float, publish_hz: float, seconds: float, t0: float = 0.0) -> list[tuple[float, int, int]]:
    """A robot publishing at min(publish_hz, 1000 / throttle) into a FIFO link that carries
    `capacity_hz` frames a second; returns (time, throttle ms, backlog in frames) at each delivery."""
    t, next_publish, next_delivery = t0, t0, t0
    queue: list[float] = []
    trace = []
    while t < t0 + seconds:
        t = min(next_publish, next_delivery)
        if t == next_publish:
            queue.append(t)
            next_publish = t + max(1.0 / publish_hz, bp.throttle_ms / 1000.0)
        if t == next_delivery:
            if queue:
                stamp = queue.pop(0)
                bp.observe(t - stamp + 0.02, now_s=t)  # 20 ms of fixed delay on top of any queueing
                trace.append((t, bp.throttle_ms, len(queue)))
            next_delivery = t + 1.0 / capacity_hz
    return trace


def test_back_pressure_raises_the_throttle_to_what_the_link_carries_then_lowers_it_again() -> None:
    """A 30 Hz camera on a link that carries 12 frames a second: over the last 20 s of a minute the
    throttle hovers around the link's pace, the backlog stays under a second, and the link stays
    busy (not throttled far below what it carries). Then the link has room again: back to none."""
    bp = BackPressure(base_ms=0, max_ms=2000, max_queue_s=MAX_BACKLOG_S)
    trace = simulate(bp, capacity_hz=12.0, publish_hz=30.0, seconds=60.0)
    late = [(t, throttle, backlog) for t, throttle, backlog in trace if t > 40.0]
    throttles = sorted(throttle for _, throttle, _ in late)
    assert 1000 / 12 / 1.6 <= throttles[len(throttles) // 2] <= 1000 / 12 * 2.0, throttles
    assert max(backlog for _, _, backlog in late) < 12
    assert len(late) / 20.0 > 0.6 * 12  # frames delivered a second: most of what the link carries
    simulate(bp, capacity_hz=60.0, publish_hz=30.0, seconds=20.0, t0=trace[-1][0])  # the link has room again
    assert bp.throttle_ms == 0


def test_back_pressure_leaves_a_fast_link_alone_however_large_its_fixed_delay() -> None:
    bp = BackPressure(base_ms=100, max_ms=2000, max_queue_s=MAX_BACKLOG_S)
    for i in range(600):  # 10 Hz, every frame 0.5 s old (a long, but not growing, path)
        assert bp.observe(0.5, now_s=i * 0.1) is None
    assert bp.throttle_ms == 100


def test_back_pressure_does_not_raise_while_the_queue_drains() -> None:
    bp = BackPressure(base_ms=0, max_ms=2000, max_queue_s=MAX_BACKLOG_S)
    bp.observe(0.01, now_s=0.0)
    ages = [2.0, 1.9, 1.8, 1.7, 1.6, 1.5, 1.4, 1.3]  # old, but each younger than the last
    assert all(bp.observe(a, now_s=2.0 + i * 0.1) is None for i, a in enumerate(ages))


def test_back_pressure_bounds() -> None:
    bp = BackPressure(base_ms=0, max_ms=300, max_queue_s=0.1)
    for i in range(2000):
        bp.observe(0.01 + i * 0.05, now_s=i * 0.05)  # a queue that never drains
    assert bp.throttle_ms == 300


def test_the_links_queue_bound_is_the_fusion_backlog_bound() -> None:
    assert RosbridgeLinkConfig().max_queue_ms == pytest.approx(MAX_BACKLOG_S * 1000)


def test_back_pressure_matches_a_slow_link_in_one_step() -> None:
    """Raw HD720 depth over 20 Mbit/s: about one frame a second. The first raise goes straight to the
    spacing the frames arrive at, not ×1.5 at a time (which would take half a minute of queueing)."""
    bp = BackPressure(base_ms=0, max_ms=2000, max_queue_s=MAX_BACKLOG_S)
    simulate(bp, capacity_hz=1.0, publish_hz=30.0, seconds=9.0)
    assert bp.throttle_ms >= 900
