"""Per-viewer live-cloud budgets: the plan (points, rate) within a byte rate, the link estimate from
timed sends, and the near-field-first thinning."""

from __future__ import annotations

import numpy as np
import pytest

from rf.fusion.view_budget import LINK_SHARE, MIN_SAMPLE_BYTES, VISER_BYTES_PER_POINT, ViewBudget
from rf.fusion.view_thinning import MAX_FAR_VOXEL_M, thin_near_first


def budget(mbps: float = 12.0) -> ViewBudget:
    return ViewBudget(mbps, max_rate_hz=30.0, min_rate_hz=10.0, near_field_points=12_000)


def test_all_points_at_full_rate_while_they_fit() -> None:
    plan = budget(100.0).plan(20_000)  # 20k points × 9 B × 30 Hz = 43 Mbit/s < 100
    assert plan.period_s == pytest.approx(1 / 30) and plan.max_points >= 20_000


def test_short_of_budget_fewer_points_first_then_a_lower_rate_never_below_the_floor() -> None:
    points_per_s = 12e6 / 8 / VISER_BYTES_PER_POINT
    small = budget().plan(4_000)  # 4k points fit 30 Hz
    assert small.period_s == pytest.approx(1 / 30) and small.max_points == int(points_per_s / 30)
    big = budget().plan(30_000)  # the near-field floor (12k) sets the rate: 13.9 Hz
    assert 1 / big.period_s == pytest.approx(points_per_s / 12_000)
    assert big.max_points == pytest.approx(12_000, abs=1)
    starved = budget(1.0).plan(30_000)  # at the 10 Hz floor: fewer points instead
    assert starved.period_s == pytest.approx(0.1)
    assert starved.max_points == int(1e6 / 8 / VISER_BYTES_PER_POINT / 10)
    assert starved.max_points * VISER_BYTES_PER_POINT / starved.period_s <= 1e6 / 8


def test_a_send_that_waits_measures_the_link_and_lowers_the_budget_then_it_grows_back() -> None:
    b = budget(12.0)
    b.send_started(0.0)
    b.send_finished(100_000, 0.0)  # first message: nothing drained yet, nothing learned
    assert b.report(0.0).link_mbps is None
    b.send_started(0.01)
    assert b.busy()
    b.send_finished(1_000, 0.1)  # waited 90 ms: the 100 kB before it took 100 ms → 1 MB/s
    assert not b.busy()
    report = b.report(0.1)
    assert report.link_mbps == pytest.approx(8.0)
    assert b.budget_bps() == pytest.approx(LINK_SHARE * 1e6)
    t = 0.2
    for _ in range(40):  # large messages drained before the next send began: the link carries more
        b.send_started(t)
        b.send_finished(2 * MIN_SAMPLE_BYTES, t + 0.001)
        t += 0.1
    assert b.report(t).link_mbps is None and b.budget_bps() == pytest.approx(12e6 / 8)


def test_without_a_ceiling_the_link_estimate_ends_once_it_carries_every_point_at_full_rate() -> None:
    b = budget()
    b.lift_ceiling()  # on loopback
    b.send_started(0.0)
    b.send_finished(100_000, 0.0)
    b.send_started(0.0)
    b.send_finished(1_000, 0.1)  # one slow drain: 8 Mbit/s
    assert b.report(0.1).link_mbps == pytest.approx(8.0)
    demand_bps = 10_000 * VISER_BYTES_PER_POINT * 30  # 10k-point clouds at 30 Hz: 21.6 Mbit/s
    t = 0.2
    while b.report(t).link_mbps is not None:  # large messages drained at once: it grows until...
        assert b.plan(10_000).budget_bps < demand_bps  # ...it would no longer limit
        b.send_started(t)
        b.send_finished(2 * MIN_SAMPLE_BYTES, t + 0.001)
        t += 0.1
        assert t < 10.0
    plan = b.plan(10_000)
    assert b.report(t).budget_mbps is None and plan.max_points == 10_000 and plan.period_s == pytest.approx(1 / 30)


def test_small_messages_time_nothing() -> None:
    b = budget()
    b.send_started(0.0)
    b.send_finished(MIN_SAMPLE_BYTES - 1, 0.0)
    b.send_started(0.0)
    b.send_finished(10, 1.0)  # a second's wait after a small message: socket buffers, not the link
    assert b.report(1.0).link_mbps is None


def test_the_operators_choice_lowers_the_budget_and_bad_values_change_nothing() -> None:
    b = budget(12.0)
    b.set_override(4.0)
    assert b.budget_bps() == pytest.approx(4e6 / 8) and b.report().override_mbps == pytest.approx(4.0)
    b.set_override(40.0)  # above the configured ceiling: the ceiling holds
    assert b.budget_bps() == pytest.approx(12e6 / 8)
    for bad in (0, -1.0, float("nan"), float("inf"), "5"):
        with pytest.raises(ValueError):
            b.set_override(bad)
    assert b.report().override_mbps == pytest.approx(40.0)
    b.set_override(None)
    assert b.report().override_mbps is None


def test_pacing_follows_the_ceiling_or_the_operators_lower_choice_over_the_link_share() -> None:
    b = budget(12.0)
    assert b.pacing_bps() == pytest.approx(12e6 / 8 / LINK_SHARE)
    b.set_override(4.0)
    assert b.pacing_bps() == pytest.approx(4e6 / 8 / LINK_SHARE)
    b.set_override(40.0)
    assert b.pacing_bps() == pytest.approx(12e6 / 8 / LINK_SHARE)
    b.lift_ceiling()
    assert b.pacing_bps() == pytest.approx(40e6 / 8 / LINK_SHARE)  # on loopback only the operator's choice
    b.set_override(None)
    assert b.pacing_bps() == float("inf")


def test_paced_sends_keep_the_budget_at_the_ceiling() -> None:
    """Sends that wait for the pace sample it as the link: the budget stays at the ceiling."""
    b = budget(12.0)
    pace_bps, t = b.pacing_bps(), 0.0
    for _ in range(20):
        b.send_started(t)
        t += 60_000 / pace_bps  # the message before took its paced time to drain
        b.send_finished(60_000, t)
    assert b.budget_bps() == pytest.approx(12e6 / 8, rel=1e-6)


def test_report_counts_the_last_two_seconds() -> None:
    b = budget()
    for i in range(20):
        b.send_started(i * 0.1)
        b.send_finished(50_000, i * 0.1)
        b.sent(5_000, 0.04, now_s=i * 0.1)
    report = b.report(1.95)
    assert report.rate_hz == pytest.approx(10.0) and report.delivered_mbps == pytest.approx(20 * 50_000 * 8 / 2 / 1e6)
    assert report.points_per_frame == 5_000 and report.far_voxel_m == 0.04
    assert b.report(10.0).rate_hz == 0.0


def test_a_bad_budget_is_refused() -> None:
    with pytest.raises(ValueError):
        ViewBudget(0.0, 30.0, 10.0, 100)


# ---------------------------------------------------------------------- thinning
def grid_cloud() -> tuple[np.ndarray, np.ndarray]:
    """A 1 cm grid on a floor from 0.2 m to 4 m ahead of a camera at the origin."""
    xs, ys = np.meshgrid(np.arange(0.2, 4.0, 0.01), np.arange(-0.5, 0.5, 0.01))
    points = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, -0.2)], axis=1).astype(np.float32)
    return points, np.zeros(3, np.float32)


def test_everything_when_it_fits() -> None:
    points, camera = grid_cloud()
    thinned = thin_near_first(points, camera, len(points), 1.0, 0.02)
    assert thinned.keep is None and thinned.far_voxel_m is None


def test_the_near_field_stays_whole_and_the_far_field_is_coarsened() -> None:
    points, camera = grid_cloud()
    dist = np.linalg.norm(points, axis=1)
    near = int((dist <= 1.0).sum())
    thinned = thin_near_first(points, camera, near + 3_000, 1.0, 0.02)
    kept = thinned.keep
    assert kept is not None and len(kept) <= near + 3_000
    assert np.all(np.diff(kept) > 0)  # in the cloud's own order
    assert (dist[kept] <= 1.0).sum() == near  # every near point
    far = points[kept][dist[kept] > 1.0]
    assert len(far) > 1_000 and thinned.far_voxel_m >= 0.02
    # ...spread over the whole far field (a voxel grid), not only its nearest part
    assert far[:, 0].max() > 3.8


def test_a_near_field_over_budget_keeps_the_nearest() -> None:
    points, camera = grid_cloud()
    thinned = thin_near_first(points, camera, 2_000, 1.0, 0.02)
    dist = np.linalg.norm(points, axis=1)
    assert len(thinned.keep) == 2_000 and thinned.far_voxel_m == MAX_FAR_VOXEL_M
    assert dist[thinned.keep].max() <= np.sort(dist)[1_999] + 1e-6


def test_a_far_field_too_big_for_the_coarsest_grid_keeps_its_nearest_voxels() -> None:
    points, camera = grid_cloud()
    dist = np.linalg.norm(points, axis=1)
    near = int((dist <= 1.0).sum())
    thinned = thin_near_first(points, camera, near + 5, 1.0, 0.02)
    assert len(thinned.keep) == near + 5 and thinned.far_voxel_m <= MAX_FAR_VOXEL_M


def test_a_lifted_ceiling_sends_everything_at_full_rate_until_the_operator_or_the_link_says_otherwise() -> None:
    b = budget(1.0)
    b.lift_ceiling()
    plan = b.plan(50_000)
    assert plan.max_points == 50_000 and plan.period_s == pytest.approx(1 / 30)
    assert b.report().ceiling_mbps is None and b.report().budget_mbps is None
    b.set_override(2.0)
    assert b.plan(50_000).max_points < 50_000 and b.report().budget_mbps == pytest.approx(2.0)
