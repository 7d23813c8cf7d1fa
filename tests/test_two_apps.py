"""Two apps in one process (two robots' servers, or a test beside a server): what one app's
lifespan does to the process must not undo the other's. Start-up freezes the objects it made out
of the cycle collector's reach (`gc.freeze`, process-wide); the first app to close must not hand
back the other's, or its teleop acks wait on ~140 ms collections again."""

from __future__ import annotations

import gc

from starlette.testclient import TestClient

from rf.config import parse_config
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from test_server_api import REPO, SIM_CONFIG


def app() -> TestClient:
    runtime = Runtime(parse_config(SIM_CONFIG, REPO / "configs"), with_viewer=False)
    return TestClient(create_app(runtime, AuthPolicy(None, loopback=True)), base_url="http://127.0.0.1")


def test_the_first_app_to_close_leaves_the_others_start_up_frozen() -> None:
    assert gc.get_freeze_count() == 0  # nothing frozen before either app starts
    first, second = app(), app()
    with first:
        frozen_by_first = gc.get_freeze_count()  # what was there when the first had started
        assert frozen_by_first > 100_000  # modules, the maze, the runtime
        with second:
            assert first.get("/api/v1/state").status_code == 200 and second.get("/api/v1/state").status_code == 200
        # The second closed: the first still runs, its start-up still frozen (less what was freed since).
        assert gc.get_freeze_count() > frozen_by_first // 2
    assert gc.get_freeze_count() == 0  # the last one closed: everything handed back


def test_serving_hides_start_up_objects_from_the_cycle_collector_until_closed() -> None:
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
