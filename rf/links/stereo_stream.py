"""The stereo stream of a link: left/right images paired by stamp, matched off the I/O thread.

A link that receives the paper's stereo stream (rectified left/right colour and their
camera_info) hands each image to `StereoPairing`, which pairs a left and a right image whose
stamps agree within `max_dt_s` (a ZED stamps both images of a grab identically, so the default
tolerance only absorbs float rounding; images of different grabs must never be paired, or a
moving robot's depth is wrong), and the pairs to `StereoWorker`, whose thread decodes and matches
them (`rf.fusion.stereo`) and publishes each result as an `RgbdFrame` in the left camera (float32
depth, NaN = no match; the left image as colour). Matching takes tens of milliseconds: on the
link's event loop it would delay odometry and commands, so the worker holds one pair at a time,
latest wins — a pair waiting when a newer one arrives is superseded, never queued.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from typing import Any, Callable

import numpy as np
import viser.transforms as vtf

from rf.fusion.errors import FusionInputError
from rf.fusion.stereo import StereoCamera, StereoMatcher, StereoMatcherConfig
from rf.latest_worker import LatestWorker
from rf.links.base import RgbdFrame

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class StereoPair:
    """Both images of one capture, as they arrived.

    left, right: encoded images (JPEG bytes of a `CompressedImage`) or (H, W, 3) uint8 arrays.
    order:       channel order of array images ("rgb" | "bgr"); encoded ones decode to BGR.
    camera:      the pair's geometry from its camera_info (full image size).
    T_base_camera: the left camera's mount from the robot's TF tree, or None (configured mount).
    """

    stamp_s: float
    left: bytes | np.ndarray
    right: bytes | np.ndarray
    camera: StereoCamera
    order: str = "bgr"
    T_base_camera: vtf.SE3 | None = None


def stereo_frame(pair: StereoPair, matcher: StereoMatcher) -> RgbdFrame:
    """Match one pair now: the `RgbdFrame` of its left camera at the matcher's scale."""
    result = matcher.compute(pair.left, pair.right, pair.camera, pair.order)
    return RgbdFrame(
        stamp_s=pair.stamp_s, depth=result.depth_m, depth_scale_m=1.0, camera=result.camera.left,
        color=result.color, color_order="bgr", T_base_camera=pair.T_base_camera,
    )  # fmt: skip


class StereoPairing:
    """Pairs left and right images by stamp; a few of each are kept while their partner is due.

    `emit(left_item, right_item, left_stamp_s)` is called once per pair (on the caller's thread),
    in arrival order; an image whose partner never comes is dropped once `keep` newer ones of its
    side have arrived (counted in `unpaired`).
    """

    def __init__(self, max_dt_s: float, emit: Callable[[Any, Any, float], None], keep: int = 4) -> None:
        if not max_dt_s >= 0:
            raise ValueError(f"max_dt_s must be >= 0, got {max_dt_s!r}")
        self.max_dt_s = float(max_dt_s)
        self._emit = emit
        self._keep = keep
        self._sides: dict[str, collections.deque] = {"left": collections.deque(), "right": collections.deque()}
        self.paired = 0
        self.unpaired = 0

    def add_left(self, stamp_s: float, item: Any) -> None:
        self._add("left", "right", stamp_s, item)

    def add_right(self, stamp_s: float, item: Any) -> None:
        self._add("right", "left", stamp_s, item)

    def _add(self, side: str, other: str, stamp_s: float, item: Any) -> None:
        partners = self._sides[other]
        best = min(range(len(partners)), key=lambda i: abs(partners[i][0] - stamp_s), default=None)
        if best is not None and abs(partners[best][0] - stamp_s) <= self.max_dt_s:
            partner_stamp, partner = partners[best]
            # Older images of either side can no longer be paired (the stream is stamp-ordered).
            self.unpaired += best
            for _ in range(best + 1):
                partners.popleft()
            mine = self._sides[side]
            while mine and mine[0][0] < stamp_s:
                mine.popleft()
                self.unpaired += 1
            self.paired += 1
            if side == "left":
                self._emit(item, partner, stamp_s)
            else:  # the pair carries the left image's stamp (the depth image's capture time)
                self._emit(partner, item, partner_stamp)
            return
        mine = self._sides[side]
        mine.append((stamp_s, item))
        while len(mine) > self._keep:
            mine.popleft()
            self.unpaired += 1


@dataclasses.dataclass(frozen=True)
class StereoStats:
    submitted: int
    matched: int
    superseded: int  # pairs replaced by a newer one before the worker took them
    failed: int  # pairs that could not be decoded or matched (logged)
    last_match_s: float | None  # decode + match + depth of the newest matched pair


class StereoWorker:
    """A thread (`rf.latest_worker`) that matches the newest submitted pair and publishes its `RgbdFrame`.

    `submit` returns at once (safe on an event loop); `publish` is called from the worker's thread.
    """

    def __init__(self, config: StereoMatcherConfig, publish: Callable[[RgbdFrame], None], name: str = "stereo") -> None:
        self._matcher = StereoMatcher(config)
        self._publish = publish
        self._worker: LatestWorker[StereoPair] = LatestWorker(self._match, f"{name}-matcher")
        self._lock = threading.Lock()  # guards the counters
        self._submitted = self._matched = self._superseded = self._failed = 0
        self._last_match_s: float | None = None

    @property
    def stats(self) -> StereoStats:
        with self._lock:
            return StereoStats(self._submitted, self._matched, self._superseded, self._failed, self._last_match_s)

    def start(self) -> None:
        self._worker.start()

    def submit(self, pair: StereoPair) -> None:
        superseded = self._worker.submit(pair)
        if superseded is not None:
            with self._lock:
                self._submitted += 1
                self._superseded += superseded

    def close(self, timeout_s: float = 5.0) -> None:
        self._worker.close(timeout_s)

    def _match(self, pair: StereoPair) -> None:
        t0 = time.perf_counter()
        try:
            frame = stereo_frame(pair, self._matcher)
        except FusionInputError as exc:
            self._count_failure(f"stereo pair at t={pair.stamp_s:.3f} dropped: {exc}")
            return
        except Exception:  # a bug must not kill the worker: count it, log it, keep going
            log.exception("stereo matching failed")
            self._count_failure(None)
            return
        with self._lock:
            self._matched += 1
            self._last_match_s = time.perf_counter() - t0
        self._publish(frame)

    def _count_failure(self, message: str | None) -> None:
        with self._lock:
            self._failed += 1
            failed = self._failed
        if message is not None:
            log.log(logging.WARNING if failed <= 20 else logging.DEBUG, "%s", message)
