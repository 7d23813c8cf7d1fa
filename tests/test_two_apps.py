"""Two apps in one process (two robots' servers, or a test beside a server): what one app's
lifespan does to the process must not undo the other's. Start-up freezes the objects it made out
of the cycle collector's reach (`gc.freeze`, process-wide); the first app to close must not hand
back the other's, or its teleop acks wait on ~140 ms collections again.

Both tests need the process to start with no app open and nothing frozen (absolute, not relative
to the start: "the last app to close hands everything back" can only be seen when no other app is
open); an app an earlier test left running fails them at the start, saying so."""

from __future__ import annotations

import gc

import pytest
from starlette.testclient import TestClient

import server.app

from rf.config import parse_config
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from test_server_api import REPO, SIM_CONFIG


def app() -> TestClient:
    runtime = Runtime(parse_config(SIM_CONFIG, REPO / "configs"), with_viewer=False)
    return TestClient(create_app(runtime, AuthPolicy(None, loopback=True)), base_url="http://127.0.0.1")


def apps_open() -> int:
    """How many apps in this process have started and not yet closed (their shared freeze's count)."""
    return server.app._frozen_apps  # noqa: SLF001


@pytest.fixture
def nothing_frozen() -> None:
    open_now, frozen = apps_open(), gc.get_freeze_count()
    if open_now:
        pytest.fail(f"{open_now} app(s) left open by earlier tests (a server or TestClient never closed, e.g. "
                    f"after a test hung): their start-up freeze ({frozen} objects) stays until they close")
    assert frozen == 0, f"{frozen} objects frozen with no app open: something called gc.freeze() and not unfreeze()"


def test_the_first_app_to_close_leaves_the_others_start_up_frozen(nothing_frozen) -> None:
    first, second = app(), app()
    with first:
        frozen_by_first = gc.get_freeze_count()  # what was there when the first had started
        assert frozen_by_first > 100_000 and apps_open() == 1  # modules, the maze, the runtime
        with second:
            assert apps_open() == 2
            assert first.get("/api/v1/state").status_code == 200 and second.get("/api/v1/state").status_code == 200
        # The second closed: the first still runs, its start-up still frozen (less what was freed since).
        assert gc.get_freeze_count() > frozen_by_first // 2 and apps_open() == 1
    assert gc.get_freeze_count() == 0 and apps_open() == 0  # the last one closed: everything handed back


def test_serving_hides_start_up_objects_from_the_cycle_collector_until_closed(nothing_frozen) -> None:
    """A full collection over start-up's objects stalls the event loop (teleop acks) for ~0.1 s.
    (Here, not in test_server_api.py: that module's own server, still running, keeps the freeze.)"""
    config = parse_config(SIM_CONFIG, REPO / "configs")
    runtime = Runtime(config, with_viewer=False)
    s = ThreadedServer(runtime, AuthPolicy(None, loopback=True))
    try:
        assert gc.get_freeze_count() > 10_000  # the imported libraries and the runtime at least
    finally:
        s.close()
    assert gc.get_freeze_count() == 0
