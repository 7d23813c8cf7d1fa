"""How much of the live cloud one viewer gets: points per frame and frames per second that fit
its link's bytes per second.

Every viewer (a console's 3D view, an XR page) has its own `ViewBudget`. Its rate is the smallest
of three: the configured ceiling (`viewer.max_mbps`; none for a viewer on the server's own
loopback, whose link is memory), the operator's own choice for this viewer (the console's quality
slider), and what the link to this viewer has been seen to carry.

The link estimate comes from the sends themselves (`send_started`, `send_finished`). A websocket
send waits until the network has taken the message before it (uvicorn's send blocks while the
transport's buffer is over its high-water mark), so a send that had to wait timed the link: the
previous message's bytes over the seconds from its hand-over to the end of the wait (the link was
busy all that time). The estimate follows those samples and the
budget stays at `LINK_SHARE` of it, so the view leaves room on the link for the drive commands. A
large message drained without waiting says the link carries more: the estimate grows by
`GROWTH_PER_SEND` a send until it no longer limits anything. While a send waits (`busy`) the
viewer gets no new cloud: latest wins, nothing queues behind a slow link.

The budget is spent in this order (`plan`): full frame rate with every point while they fit; then
fewer points per frame (the caller thins the far field first, `rf.fusion.view_thinning`); and only
when a frame would drop below `near_field_points`, a lower frame rate, down to `min_rate_hz`.

Bytes are the messages' as sent (the server declines the websocket's permessage-deflate). A
viser cloud costs 9 B a point; the XR stream's deflated messages cost what the scene lets them,
which `sent` learns from the messages themselves.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

VISER_BYTES_PER_POINT = 9  # viser's float16 xyz + uint8 rgb (the XR stream's is rf.fusion.cloud_packet's)
LINK_SHARE = 0.8  # of the measured link rate, the rest left for commands and telemetry
BLOCKED_S = 0.005  # a send that took longer than this waited for the network
MIN_SAMPLE_BYTES = 16_384  # smaller sends fit in socket buffers and time nothing
GROWTH_PER_SEND = 1.1
SAMPLE_WEIGHT = 0.3  # of a new sample (link rate, bytes per point) in its running estimate
MIN_POINTS_FOR_SIZE = 100  # smaller clouds are mostly header: they say nothing of a point's size
WINDOW_S = 2.0  # delivered figures are over this window


@dataclasses.dataclass(frozen=True)
class StreamPlan:
    """What the next cloud to this viewer may be."""

    period_s: float  # at least this long after the previous one
    max_points: int
    budget_bps: float  # bytes per second the plan fits


@dataclasses.dataclass(frozen=True)
class BudgetReport:
    """Telemetry of one viewer's stream (what the console shows)."""

    ceiling_mbps: float | None  # None: no ceiling (a viewer on the server's loopback)
    override_mbps: float | None
    link_mbps: float | None  # None: the link has not limited this viewer
    budget_mbps: float | None  # None: unlimited (no ceiling, no override, the link has room)
    delivered_mbps: float  # bytes that reached the network over the last WINDOW_S
    rate_hz: float  # clouds sent over the last WINDOW_S
    points_per_frame: int | None  # of the last cloud
    far_voxel_m: float | None  # the far field's voxel in the last cloud; None: not thinned


class ViewBudget:
    """One viewer's live-cloud budget. Thread-safe: the network side reports sends, the cloud
    sender asks for plans."""

    @classmethod
    def of(cls, viewer, bytes_per_point: int = VISER_BYTES_PER_POINT) -> "ViewBudget":
        """The budget `viewer` (an `rf.config.ViewerConfig`) sets for one viewer."""
        return cls(viewer.max_mbps, viewer.cloud_rate_hz, viewer.min_cloud_rate_hz, viewer.near_field_points,
                   bytes_per_point)

    def __init__(self, ceiling_mbps: float, max_rate_hz: float, min_rate_hz: float, near_field_points: int,
                 bytes_per_point: int = VISER_BYTES_PER_POINT) -> None:
        if not (ceiling_mbps > 0 and max_rate_hz > 0 and min_rate_hz > 0 and near_field_points > 0):
            raise ValueError("a view budget needs ceiling_mbps, max_rate_hz, min_rate_hz and near_field_points > 0")
        self.ceiling_bps: float = ceiling_mbps * 1e6 / 8  # math.inf: no ceiling (lift_ceiling)
        # A floor above the ceiling rate means: never slower than the ceiling rate.
        self.max_rate_hz, self.min_rate_hz = max_rate_hz, min(min_rate_hz, max_rate_hz)
        self.near_field_points = near_field_points
        self.bytes_per_point: float = bytes_per_point  # of the viewer's messages (learnt by `sent` when they vary)
        self._override_bps: float | None = None
        self._link_bps: float | None = None
        self._sending_since_s: float | None = None
        self._previous_bytes = 0  # the message the next send's wait drains
        self._previous_s = 0.0  # when it was handed over
        self._lock = threading.Lock()
        self._delivered: list[tuple[float, int]] = []  # (monotonic s, bytes) per finished send
        self._frames: list[float] = []  # monotonic s per cloud handed over
        self._last_points: int | None = None
        self._last_far_voxel_m: float | None = None
        self._demand_bps = math.inf  # every point of the latest cloud at the full rate (set by `plan`)

    def lift_ceiling(self) -> None:
        """No configured ceiling for this viewer (it is on the server's loopback); the link estimate
        and the operator's choice still hold."""
        with self._lock:
            self.ceiling_bps = math.inf

    # ------------------------------------------------------------------ the operator's choice
    def set_override(self, mbps: float | None) -> None:
        """This viewer's own ceiling in Mbit/s (above the configured one it has no effect); None clears it."""
        if mbps is not None and not (isinstance(mbps, (int, float)) and math.isfinite(mbps) and mbps > 0):
            raise ValueError(f"a view budget must be a positive number of Mbit/s, not {mbps!r}")
        with self._lock:
            self._override_bps = None if mbps is None else mbps * 1e6 / 8

    # ------------------------------------------------------------------ the network side
    def send_started(self, now_s: float | None = None) -> None:
        with self._lock:
            self._sending_since_s = time.monotonic() if now_s is None else now_s

    def send_finished(self, nbytes: int, now_s: float | None = None) -> None:
        """A send of `nbytes` handed over (its await returned, so the message before it had drained)."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            started_s, self._sending_since_s = self._sending_since_s, None
            drained, self._previous_bytes = self._previous_bytes, nbytes
            handed_s, self._previous_s = self._previous_s, now_s
            self._delivered.append((now_s, nbytes))
            _trim(self._delivered, now_s)
            if started_s is None or drained < MIN_SAMPLE_BYTES:
                return
            if now_s - started_s > BLOCKED_S:
                sample = drained / max(now_s - handed_s, 1e-6)
                self._link_bps = sample if self._link_bps is None else (
                    (1 - SAMPLE_WEIGHT) * self._link_bps + SAMPLE_WEIGHT * sample)
            elif self._link_bps is not None:
                self._link_bps *= GROWTH_PER_SEND
                if LINK_SHARE * self._link_bps > min(self.ceiling_bps, self._demand_bps):
                    self._link_bps = None  # the ceiling limits again, or nothing does: not the link

    def busy(self) -> bool:
        """A send to this viewer is still waiting for the network."""
        with self._lock:
            return self._sending_since_s is not None

    # ------------------------------------------------------------------ the cloud sender
    def budget_bps(self) -> float:
        with self._lock:
            return self._budget_bps_locked()

    def _budget_bps_locked(self) -> float:
        bps = self.ceiling_bps
        if self._override_bps is not None:
            bps = min(bps, self._override_bps)
        if self._link_bps is not None:
            bps = min(bps, LINK_SHARE * self._link_bps)
        return bps

    def pacing_bps(self) -> float:
        """The rate bytes to this viewer may leave the server at (math.inf: any): its ceiling, or
        the operator's lower choice, over `LINK_SHARE`. Paced so, a scene or a cloud goes out no
        faster than the link this budget assumes, and queues nowhere on the way; and the link
        estimate, which times the sends, sees the pace as a link that fits the ceiling exactly."""
        with self._lock:
            bps = self.ceiling_bps if self._override_bps is None else min(self.ceiling_bps, self._override_bps)
        return bps / LINK_SHARE

    def plan(self, available_points: int) -> StreamPlan:
        """The next cloud's period and size, for a cloud of `available_points` points."""
        with self._lock:
            self._demand_bps = available_points * self.bytes_per_point * self.max_rate_hz
            bps = self._budget_bps_locked()
        if math.isinf(bps):
            return StreamPlan(1.0 / self.max_rate_hz, max(1, available_points), bps)
        points_per_s = bps / self.bytes_per_point
        wanted = max(1, min(available_points, self.near_field_points))
        # Full rate while a frame of `wanted` points fits; slower (not below min_rate_hz) otherwise.
        rate_hz = min(self.max_rate_hz, max(self.min_rate_hz, points_per_s / wanted))
        max_points = max(1, int(points_per_s / rate_hz))
        return StreamPlan(1.0 / rate_hz, max_points, bps)

    def sent(self, n_points: int, far_voxel_m: float | None, message_bytes: int | None = None,
             now_s: float | None = None) -> None:
        """A cloud of `n_points` went to this viewer; with `message_bytes` (a compressed format, whose
        bytes per point vary with the scene) the plans follow what its points have been costing."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._frames.append(now_s)
            _trim(self._frames, now_s)
            self._last_points, self._last_far_voxel_m = n_points, far_voxel_m
            if message_bytes is not None and n_points >= MIN_POINTS_FOR_SIZE:
                self.bytes_per_point += SAMPLE_WEIGHT * (message_bytes / n_points - self.bytes_per_point)

    def report(self, now_s: float | None = None) -> BudgetReport:
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            _trim(self._delivered, now_s)
            _trim(self._frames, now_s)
            to_mbps = 8 / 1e6
            return BudgetReport(
                ceiling_mbps=None if math.isinf(self.ceiling_bps) else self.ceiling_bps * to_mbps,
                override_mbps=None if self._override_bps is None else self._override_bps * to_mbps,
                link_mbps=None if self._link_bps is None else self._link_bps * to_mbps,
                budget_mbps=None if math.isinf(budget := self._budget_bps_locked()) else budget * to_mbps,
                delivered_mbps=sum(n for _, n in self._delivered) / WINDOW_S * to_mbps,
                rate_hz=len(self._frames) / WINDOW_S,
                points_per_frame=self._last_points,
                far_voxel_m=self._last_far_voxel_m,
            )


def _trim(events: list, now_s: float) -> None:
    """Drop entries (a float stamp, or a tuple starting with one) older than WINDOW_S."""
    cut = 0
    while cut < len(events) and (events[cut][0] if isinstance(events[cut], tuple) else events[cut]) < now_s - WINDOW_S:
        cut += 1
    del events[:cut]
