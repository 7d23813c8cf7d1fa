"""viser's scene changes from the viewer's threads, while viser's loop waits on the same events.

`asyncio.Event.set()` from a foreign thread iterates the event's waiters while the loop adds and
removes them ("deque mutated during iteration", what killed the viewer's camera loop under load);
`run_on_loop` makes the change on the loop's thread, where it cannot interleave.
"""

from __future__ import annotations

import asyncio
import sys
import threading
import time

import pytest

from server.viewer.viser_loop import run_on_loop


@pytest.fixture
def busy_loop():
    """A loop whose 200 tasks keep waiting on, and clearing, one event (as viser's senders do)."""
    loop = asyncio.new_event_loop()
    ready = threading.Event()
    holder = {}

    async def waiter(event: asyncio.Event) -> None:
        while True:
            try:
                await asyncio.wait_for(event.wait(), 0.001)
            except TimeoutError:
                pass
            event.clear()

    async def main() -> None:
        holder["event"] = asyncio.Event()
        for _ in range(200):
            asyncio.get_running_loop().create_task(waiter(holder["event"]))
        ready.set()
        await asyncio.sleep(3600)

    def run() -> None:
        try:
            loop.run_until_complete(main())
        except asyncio.CancelledError:  # the teardown below cancels main with the waiters
            pass

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    ready.wait(5)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads often: the race shows within a second
    yield loop, holder["event"]
    sys.setswitchinterval(interval)
    loop.call_soon_threadsafe(lambda: [task.cancel() for task in asyncio.all_tasks(loop)])
    thread.join(5)
    loop.close()


def pulse_for(seconds: float, pulse) -> list[Exception]:
    errors, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            pulse()
        except (RuntimeError, asyncio.InvalidStateError) as exc:  # the two faces of the race (see below)
            errors.append(exc)
    return errors


def test_setting_the_event_from_another_thread_races_the_loop(busy_loop) -> None:
    """The cause, pinned: if this stops failing, viser's (or asyncio's) behaviour changed."""
    loop, event = busy_loop

    def pulse() -> None:
        event.clear()
        event.set()

    errors = pulse_for(3.0, pulse)
    # Mostly "deque mutated during iteration"; now and then set() meets a waiter's future that the
    # loop finished between set()'s done() check and its set_result() (InvalidStateError).
    assert errors and all("deque mutated during iteration" in str(e) or isinstance(e, asyncio.InvalidStateError) for e in errors)


def test_the_same_changes_run_on_the_loop_never_race(busy_loop) -> None:
    loop, event = busy_loop

    def pulse() -> None:
        event.clear()
        event.set()

    errors = pulse_for(3.0, lambda: run_on_loop(loop, pulse))
    assert errors == []


def test_run_on_loop_returns_the_result_and_the_exception_and_times_out() -> None:
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        assert run_on_loop(loop, lambda: threading.current_thread()) is thread
        with pytest.raises(ZeroDivisionError):
            run_on_loop(loop, lambda: 1 / 0)
        loop.call_soon_threadsafe(time.sleep, 0.5)  # the loop busy
        with pytest.raises(TimeoutError, match="did not run the update"):
            run_on_loop(loop, lambda: None, timeout_s=0.05)
        assert asyncio.run_coroutine_threadsafe(_on_loop(loop), loop).result(2) == "direct"
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)
        loop.close()


async def _on_loop(loop: asyncio.AbstractEventLoop) -> str:
    # Already on the loop: run at once (waiting for itself would deadlock).
    return run_on_loop(loop, lambda: "direct", timeout_s=0.01)
