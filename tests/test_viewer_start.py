"""Two 3D views started at once in one process (two runtimes, as two robots' servers would be):
viser's start-up swaps process-wide state for its duration (the event-loop policy, for uvloop,
and `sys.stdout`, for viser's banner); both must be back as they were afterwards, whatever the
order the two starts end in."""

from __future__ import annotations

import asyncio
import sys
import threading

from rf.config import parse_config
from server.runtime import Runtime
from server.threaded import free_port
from test_server_api import REPO, SIM_CONFIG


def start_together(runtimes: list[Runtime]) -> None:
    barrier = threading.Barrier(len(runtimes))

    def start(runtime: Runtime) -> None:
        barrier.wait()
        runtime.viewer.start()

    threads = [threading.Thread(target=start, args=(r,)) for r in runtimes]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30)


def test_concurrent_viewer_starts_restore_the_loop_policy_and_stdout() -> None:
    policy, stdout = asyncio.get_event_loop_policy(), sys.stdout
    try:
        for _ in range(4):  # an unlucky order (the later start ending last) in about half of the tries
            runtimes = [Runtime(parse_config({**SIM_CONFIG, "server": {"viser_port": free_port()}}, REPO / "configs"),
                                with_viewer=True) for _ in range(2)]
            try:
                start_together(runtimes)
                assert all(r.viewer.server is not None for r in runtimes)
                assert asyncio.get_event_loop_policy() is policy
                assert sys.stdout is stdout
            finally:
                for runtime in runtimes:
                    runtime.viewer.close()
                    runtime.arbiter.close()
    finally:  # the next tests get the process as it was, even after a failure here
        asyncio.set_event_loop_policy(policy)
        sys.stdout = stdout
