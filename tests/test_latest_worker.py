"""The latest-wins worker the localiser and the stereo matcher run on (rf/latest_worker.py): at
most one item waits, a newer one replaces it, nothing queues; close drops what waits."""

from __future__ import annotations

import threading

import pytest

from rf.latest_worker import LatestWorker
from support import wait_for


def test_items_submitted_while_busy_are_superseded_by_the_newest() -> None:
    handled: list[int] = []
    release = threading.Event()
    busy = threading.Event()

    def handle(item: int) -> None:
        busy.set()
        release.wait(5.0)
        handled.append(item)

    worker: LatestWorker[int] = LatestWorker(handle, "test-latest")
    assert worker.submit(0) is False  # before start: it waits for the thread
    worker.start()
    assert busy.wait(5.0)  # 0 is in hand
    assert [worker.submit(i) for i in (1, 2, 3)] == [False, True, True]  # 2 replaced 1, 3 replaced 2
    release.set()
    wait_for(lambda: handled == [0, 3], what="the item in hand, then only the newest")
    worker.close()
    assert worker.submit(4) is None and handled == [0, 3]  # closed: dropped


def test_close_drops_the_waiting_item_and_start_after_close_refuses() -> None:
    handled: list[str] = []
    worker: LatestWorker[str] = LatestWorker(handled.append, "test-latest")
    worker.submit("never")
    worker.close()
    assert worker.closed and not worker.started and handled == []
    with pytest.raises(RuntimeError, match="closed"):
        worker.start()
