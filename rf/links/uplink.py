"""The robot → server uplink, measured: bytes a second, camera frames a second, their age and decode
cost (`UplinkMeter`), and the back-pressure that keeps frames from queueing on it (`BackPressure`).

A frame's age at arrival is `time.time()` − its capture stamp (robot and server clocks in sync:
chrony/NTP). It holds the link's fixed delay (its round trip, the frame's own transmission time)
and whatever queueing there is; only the queueing is back-pressure's business, so `BackPressure`
reads the *queueing delay*: the age less the least age of the last `baseline_s` (as a congestion
controller reads its round trip against the least one seen).
"""

from __future__ import annotations

import collections
import dataclasses
import statistics
import threading
import time

import numpy as np


@dataclasses.dataclass(frozen=True)
class UplinkStatus:
    """What the telemetry shows of the uplink (None: not measured yet, or no camera frames)."""

    transport: str  # e.g. "compressedDepth rvl (16UC1) + compressed colour", "raw"
    mbps: float | None  # everything the link received over the window, Mbit/s
    frame_rate_hz: float | None  # depth frames received a second
    frame_age_ms: float | None  # median age at arrival (capture → received)
    decode_ms: float | None  # mean decode cost per depth frame (its colour included)
    throttle_ms: int | None  # the camera spacing now asked of the robot (rosbridge); None: no throttle


class UplinkMeter:
    """Sliding-window figures of one link's uplink. Thread-safe; cheap enough for every message."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._bytes: collections.deque[tuple[float, int]] = collections.deque()  # (monotonic, bytes)
        self._frames: collections.deque[tuple[float, float]] = collections.deque()  # (monotonic, age s)
        self._decode: collections.deque[tuple[float, float]] = collections.deque()  # (monotonic, s)
        self._lock = threading.Lock()

    def received(self, n_bytes: int, now_s: float | None = None) -> None:
        """A message of `n_bytes` arrived (any topic)."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._bytes.append((now_s, n_bytes))
            self._trim(now_s)

    def frame(self, age_s: float, now_s: float | None = None) -> None:
        """A depth frame arrived `age_s` after its capture."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._frames.append((now_s, age_s))
            self._trim(now_s)

    def decoded(self, seconds: float, now_s: float | None = None) -> None:
        """Time spent decoding a camera message (depth or colour)."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._decode.append((now_s, seconds))
            self._trim(now_s)

    def _trim(self, now_s: float) -> None:
        for series in (self._bytes, self._frames, self._decode):
            while series and series[0][0] < now_s - self.window_s:
                series.popleft()

    def status(self, transport: str, throttle_ms: int | None, now_s: float | None = None) -> UplinkStatus:
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            self._trim(now_s)
            n_bytes = sum(n for _, n in self._bytes)
            ages = [age for _, age in self._frames]
            decode_s = sum(s for _, s in self._decode)
            span_s = min(self.window_s, now_s - self._bytes[0][0]) if self._bytes else 0.0
        return UplinkStatus(
            transport=transport,
            mbps=n_bytes * 8 / 1e6 / span_s if span_s > 0.2 else None,
            frame_rate_hz=len(ages) / self.window_s if ages else None,
            frame_age_ms=statistics.median(ages) * 1e3 if ages else None,
            decode_ms=decode_s / len(ages) * 1e3 if ages else None,
            throttle_ms=throttle_ms,
        )


class BackPressure:
    """The camera throttle that keeps frames from queueing on the uplink.

    Feed it every depth frame's age; it answers a new throttle (ms between frames) when one is due:
    - raise when the median queueing delay of the last `votes` frames exceeds `max_queue_s` and the
      newest frame's is no smaller (a queue that is already draining needs no more): to 1.25 × the
      spacing at which those frames arrived (a little under what the link demonstrably carries, so
      the queue drains) or ×1.5 (at least one 30 Hz frame period more), whichever is larger, up to
      `max_ms`;
    - lower (÷1.5, down to `base_ms`) once the frames of the last `recover_s` waited under half of it
      at the median and under all of it at the 80th percentile (a busy machine's odd late frame
      does not hold the throttle up for ever).
    After each change it holds for `hold_s`: frames already on their way say nothing of the new rate.
    Multiplicative both ways: at the link's capacity the throttle hovers within a factor of 1.5 of
    it, and frames never queue for more than a few seconds (the socket buffers').
    """

    FRAME_PERIOD_MS = 33  # one frame at 30 Hz: the least step up from no throttle

    def __init__(self, base_ms: int, max_ms: int, max_queue_s: float, *, hold_s: float = 1.0,
                 recover_s: float = 2.0, baseline_s: float = 20.0, votes: int = 5) -> None:
        self.base_ms, self.max_ms, self.max_queue_s = base_ms, max(max_ms, base_ms), max_queue_s
        self.hold_s, self.recover_s, self.baseline_s, self.votes = hold_s, recover_s, baseline_s, votes
        self.throttle_ms = base_ms
        self._ages: collections.deque[tuple[float, float]] = collections.deque()  # (t, age) for the baseline
        self._recent: collections.deque[float] = collections.deque(maxlen=votes)  # queueing delays since the hold
        self._arrivals: collections.deque[float] = collections.deque(maxlen=votes)  # their arrival times
        self._since_change: collections.deque[tuple[float, float]] = collections.deque()  # (t, delay) for recovery
        self._changed_s = -float("inf")

    def queue_delay_s(self, age_s: float, now_s: float) -> float:
        """`age_s` less the least age of the last `baseline_s` (this frame's included)."""
        self._ages.append((now_s, age_s))
        while self._ages[0][0] < now_s - self.baseline_s:
            self._ages.popleft()
        return age_s - min(a for _, a in self._ages)

    def observe(self, age_s: float, now_s: float | None = None) -> int | None:
        """A depth frame arrived `age_s` after capture; the new throttle in ms if it changes, else None."""
        now_s = time.monotonic() if now_s is None else now_s
        delay_s = self.queue_delay_s(age_s, now_s)
        if now_s - self._changed_s < self.hold_s:
            return None
        self._recent.append(delay_s)
        self._arrivals.append(now_s)
        self._since_change.append((now_s, delay_s))
        while self._since_change[0][0] < now_s - self.recover_s:
            self._since_change.popleft()
        queued = len(self._recent) == self.votes and statistics.median(self._recent) > self.max_queue_s
        if queued and delay_s >= statistics.median(self._recent):
            carried_ms = (self._arrivals[-1] - self._arrivals[0]) / (len(self._arrivals) - 1) * 1000
            raised = max(round(self.throttle_ms * 1.5), self.throttle_ms + self.FRAME_PERIOD_MS, round(carried_ms * 1.25))
            return self._change(min(self.max_ms, raised), now_s)
        if self.throttle_ms > self.base_ms and now_s - self._changed_s >= self.hold_s + self.recover_s and self._calm():
            lowered = round(self.throttle_ms / 1.5)
            return self._change(self.base_ms if lowered - self.base_ms < self.FRAME_PERIOD_MS / 2 else lowered, now_s)
        return None

    def _calm(self) -> bool:
        delays = [d for _, d in self._since_change]
        return bool(delays) and float(np.median(delays)) < self.max_queue_s / 2 and float(np.percentile(delays, 80)) < self.max_queue_s

    def _change(self, throttle_ms: int, now_s: float) -> int | None:
        if throttle_ms == self.throttle_ms:
            return None
        self.throttle_ms = throttle_ms
        self._changed_s = now_s
        self._recent.clear()
        self._arrivals.clear()
        self._since_change.clear()
        return throttle_ms
