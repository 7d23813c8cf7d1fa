"""A thread that handles the newest item handed to it: latest wins, nothing queues.

For work that takes longer than items arrive and where only the newest item matters (matching a
stereo pair, registering a frame to the map): `submit` returns at once (safe on an event loop or
a link's I/O thread); at most one item waits, and a newer one replaces it. `handle` runs on the
worker's thread, one item at a time; an exception it raises is logged (with the worker's name; the
same error on the items after it only once, until an item succeeds) and the worker takes the next
item: a bug in one frame must not leave `submit` feeding a dead thread.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Generic, TypeVar

T = TypeVar("T")

log = logging.getLogger(__name__)


class LatestWorker(Generic[T]):
    def __init__(self, handle: Callable[[T], None], name: str) -> None:
        self._handle = handle
        self._name = name
        self._cond = threading.Condition()
        self._pending: T | None = None
        self._closed = False
        self._thread: threading.Thread | None = None

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def started(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        """Start the thread (once; again is a no-op). RuntimeError once closed."""
        with self._cond:
            if self._closed:
                raise RuntimeError(f"the {self._name} worker is closed")
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
                self._thread.start()

    def submit(self, item: T) -> bool | None:
        """Hand `item` over: None when closed (dropped), else whether it replaced one still waiting.
        Before `start` the item waits for the thread."""
        with self._cond:
            if self._closed:
                return None
            superseded = self._pending is not None
            self._pending = item
            self._cond.notify()
            return superseded

    def close(self, timeout_s: float = 5.0) -> None:
        """Drop what waits, stop the thread (after the item in hand) and join it; idempotent."""
        with self._cond:
            self._closed = True
            self._pending = None
            self._cond.notify_all()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def _run(self) -> None:
        failed = ""  # the last item's error: the same one again is not logged again (a frame rate of tracebacks)
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._closed)
                if self._closed:
                    return
                item, self._pending = self._pending, None
            try:
                self._handle(item)
                failed = ""
            except Exception as exc:
                if repr(exc) != failed:
                    log.exception("the %s worker's handler failed; it goes on with the next item", self._name)
                failed = repr(exc)
