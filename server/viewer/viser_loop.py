"""Running viser updates on viser's own event loop.

viser (1.1) wakes the sender of each message buffer with an `asyncio.Event` that its `push` sets
from whichever thread changes the scene; `asyncio.Event` is not thread-safe, and a `set()` from
another thread iterates the event's waiters while the loop adds and removes them: under load the
viewer's 30 Hz camera thread died on `RuntimeError: deque mutated during iteration`. Changes made
on viser's loop thread set the event there, where the loop's own waits cannot interleave with it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from typing import Callable, TypeVar

T = TypeVar("T")


def run_on_loop(loop: asyncio.AbstractEventLoop, fn: Callable[[], T], timeout_s: float = 2.0) -> T:
    """`fn()` run on `loop`'s thread (at once when already there); its result, or its exception.

    Raises TimeoutError when the loop did not run it within `timeout_s` (a stopped or stalled loop);
    it may still run later."""
    if _running(loop):
        return fn()
    future: concurrent.futures.Future[T] = concurrent.futures.Future()

    def call() -> None:
        if not future.set_running_or_notify_cancel():
            return
        try:
            future.set_result(fn())
        except BaseException as exc:  # handed to the caller's thread
            future.set_exception(exc)

    loop.call_soon_threadsafe(call)
    try:
        return future.result(timeout=timeout_s)
    except concurrent.futures.TimeoutError:
        future.cancel()
        raise TimeoutError(f"viser's event loop did not run the update within {timeout_s} s") from None


def _running(loop: asyncio.AbstractEventLoop) -> bool:
    """Whether this thread is running `loop` now."""
    try:
        return asyncio.get_running_loop() is loop
    except RuntimeError:  # no loop runs in this thread
        return False
