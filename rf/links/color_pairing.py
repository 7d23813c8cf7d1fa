"""Which colour image goes with each depth image (nearest stamp), for links whose robot publishes
the two on separate topics (rosbridge, Zenoh)."""

from __future__ import annotations

import collections
from typing import Any, Callable


class ColorPairing:
    """Pairs each depth image with the colour image nearest in stamp (within `max_dt_s`).

    Bounded: a few pending depth frames and colour frames at most. A depth frame is emitted with its
    match, or without colour once a colour newer than it by more than `max_dt_s` shows that no match
    is coming, or when the pending queue overflows.
    """

    def __init__(self, max_dt_s: float, emit: Callable[[Any, Any], None], keep: int = 4) -> None:
        self.max_dt_s = max_dt_s
        self._emit = emit
        self._depth: collections.deque = collections.deque()
        self._color: collections.deque = collections.deque(maxlen=keep)
        self._keep = keep

    def add_depth(self, stamp_s: float, item: Any) -> None:
        self._depth.append((stamp_s, item))
        self._match()

    def add_color(self, stamp_s: float, item: Any) -> None:
        self._color.append((stamp_s, item))
        self._match()

    def _match(self) -> None:
        while self._depth:
            stamp_s, depth = self._depth[0]
            best = min(self._color, key=lambda c: abs(c[0] - stamp_s), default=None)
            if best is not None and abs(best[0] - stamp_s) <= self.max_dt_s:
                newer_may_be_closer = best is self._color[-1] and best[0] < stamp_s
                if newer_may_be_closer and len(self._depth) <= self._keep:
                    return  # the next colour could sit even closer; wait for it
                self._depth.popleft()
                self._emit(depth, best[1])
            elif (self._color and self._color[-1][0] > stamp_s + self.max_dt_s) or len(self._depth) > self._keep:
                self._depth.popleft()
                self._emit(depth, None)
            else:
                return
