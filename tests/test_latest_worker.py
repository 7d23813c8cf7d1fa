"""The latest-wins worker the localiser and the stereo matcher run on (rf/latest_worker.py): at
most one item waits, a newer one replaces it, nothing queues; close drops what waits."""

from __future__ import annotations

import logging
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


def test_a_handler_that_raises_is_logged_and_the_worker_takes_the_next_item(caplog) -> None:
    handled: list[int] = []

    def handle(item: int) -> None:
        if item == 0:
            raise ValueError("a bad frame")
        handled.append(item)

    worker: LatestWorker[int] = LatestWorker(handle, "test-latest")
    worker.start()
    with caplog.at_level(logging.ERROR, logger="rf.latest_worker"):
        worker.submit(0)
        wait_for(lambda: any("test-latest" in r.getMessage() for r in caplog.records), what="the failure logged")
        worker.submit(1)
        wait_for(lambda: handled == [1], what="the next item handled by the same worker")
    worker.close()
    (record,) = [r for r in caplog.records if "test-latest" in r.getMessage()]
    assert record.exc_info is not None and "a bad frame" in str(record.exc_info[1])


def test_the_same_failure_item_after_item_is_logged_once_until_an_item_succeeds(caplog) -> None:
    """A handler failing on every frame must not log a traceback per frame."""
    outcome = {"fail": True}
    done: list[int] = []

    def handle(item: int) -> None:
        done.append(item)
        if outcome["fail"]:
            raise ValueError("no map yet")

    worker: LatestWorker[int] = LatestWorker(handle, "test-latest")
    worker.start()

    def run(item: int) -> None:
        worker.submit(item)
        wait_for(lambda: item in done, what=f"item {item} handled")

    with caplog.at_level(logging.ERROR, logger="rf.latest_worker"):
        for item in (0, 1, 2):
            run(item)
        assert len(caplog.records) == 1
        outcome["fail"] = False
        run(3)
        outcome["fail"] = True
        run(4)  # failing again after a success: logged again
        wait_for(lambda: len(caplog.records) == 2, what="the new failure logged")
    worker.close()
