"""Helpers several test modules (and benches) share: polling for a condition, a link that records
commands, the threaded simulator feeding a fusion worker, a websocket handshake refused by a
middleware on a server without the denial response extension."""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from typing import Callable, Iterator, TypeVar

import viser.transforms as vtf

from rf.fusion import FusionConfig, FusionPipeline, LiveCloud, PoseBuffer
from rf.links.base import LinkDown, LinkState, RobotLink, VelocityCommand
from rf.sim.config import SimLinkConfig
from rf.sim.link import SimLink

T = TypeVar("T")
# The mutation bench's shorter bound on waits (bench/mutation.py sets RF_TEST_WAIT_S: there a test
# that waits in vain, for what a mutant broke, costs its bound); None in every other run.
BENCH_WAIT_S = float(os.environ["RF_TEST_WAIT_S"]) if "RF_TEST_WAIT_S" in os.environ else None
# A wait_for's bound where its caller names none: ample, on a loaded CI machine, for what threads of
# this process (or a board on a pty) do in milliseconds.
DEFAULT_WAIT_S = 5.0 if BENCH_WAIT_S is None else BENCH_WAIT_S


def wait_for(predicate: Callable[[], T], timeout_s: float | None = None, what: str = "condition",
             poll_s: float = 0.01) -> T:
    """Poll until `predicate()` is truthy and return its value; AssertionError naming `what` on
    timeout (`timeout_s`, DEFAULT_WAIT_S if None)."""
    timeout_s = DEFAULT_WAIT_S if timeout_s is None else timeout_s
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


class RecordingLink(RobotLink):
    """A connected link that keeps every command it is handed (refusing them once closed)."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: list[VelocityCommand] = []

    def start(self) -> None:
        self._set_status(LinkState.CONNECTED)

    def send_velocity(self, command: VelocityCommand) -> None:
        if not self.connected:
            raise LinkDown("recording link is down")
        self.sent.append(command)

    def close(self) -> None:
        self._set_status(LinkState.CLOSED)


def refused_without_denial_extension(middleware_around: Callable, scope: dict) -> list[dict]:
    """What `middleware_around(app)` sends when it refuses the websocket handshake `scope` on a
    server without the websocket denial response extension (uvicorn has it; others may not): that
    server raises on the extension's messages, so a refusal falls back to a close. `app` fails the
    test if the handshake reaches it."""

    async def app(scope, receive, send) -> None:
        raise AssertionError("a refused websocket handshake reached the app")

    sent: list[dict] = []

    async def receive() -> dict:
        return {"type": "websocket.connect"}

    async def send(message: dict) -> None:
        if message["type"].startswith("websocket.http."):
            raise RuntimeError("no denial response extension")
        sent.append(message)

    asyncio.run(middleware_around(app)(scope, receive, send))
    return sent


def local_test_client(app):
    """Starlette's in-process client as the console is: on a loopback host (the browser guard
    refuses the default "testserver" Host) and sending JSON (state-changing calls need it)."""
    from starlette.testclient import TestClient

    return TestClient(app, base_url="http://127.0.0.1", headers={"Content-Type": "application/json"})


def app_routes(routes, prefix: str = "") -> list[tuple[str, object]]:
    """Every (path, route) of an app, routers included (FastAPI keeps an included router as one
    `_IncludedRouter` entry of `app.routes`): what a test walks so that no route added later escapes it."""
    found = []
    for route in routes:
        included = getattr(route, "original_router", None)
        if included is not None:
            found += app_routes(included.routes, prefix + route.include_context.prefix)
        else:
            found.append((prefix + getattr(route, "path", ""), route))
    return found


@contextlib.contextmanager
def sim_into_fusion(
    config: SimLinkConfig, T_base_camera: vtf.SE3, pose_buffer_s: float | None = None
) -> Iterator[tuple[SimLink, FusionPipeline, list[LiveCloud]]]:
    """The threaded simulator's odometry into a PoseBuffer and its frames into a FusionPipeline
    worker (default fusion settings), as `rf serve` wires a link, minus the views; both started.
    Yields (link, pipeline, every cloud fused, in order); both closed on exit."""
    link = SimLink(config, T_base_camera)
    poses = PoseBuffer() if pose_buffer_s is None else PoseBuffer(pose_buffer_s)
    pipeline = FusionPipeline(FusionConfig(), T_base_camera, link.T_world_odom, poses)
    clouds: list[LiveCloud] = []
    pipeline.clouds.subscribe(clouds.append)
    link.odometry.subscribe(poses.add)
    link.rgbd.subscribe(pipeline.submit)
    pipeline.start()
    link.start()
    try:
        yield link, pipeline, clouds
    finally:
        link.close()
        pipeline.close()
