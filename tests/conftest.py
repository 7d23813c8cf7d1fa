"""Shared test fixtures: the real data in ../shared/fixtures, and components the tests need."""

from __future__ import annotations

import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
FIXTURES = pathlib.Path(os.environ.get("RF_FIXTURES", REPO.parent / "shared" / "fixtures"))


def require(component: str, available: bool, how: str) -> None:
    """Skip when a component is missing on a developer machine; fail in CI (`CI` set)."""
    if available:
        return
    message = f"{component} is missing: {how}"
    if os.environ.get("CI"):
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(scope="session")
def fixtures_dir() -> pathlib.Path:
    require("shared fixtures", FIXTURES.is_dir(), f"expected {FIXTURES} (set RF_FIXTURES)")
    return FIXTURES


@pytest.fixture(autouse=True)
def _root_logging_restored():
    """Tests that run `rf.cli.main` configure the root logger with a handler on the captured
    stderr; put the root logger back after each, so server threads of later tests do not log
    into a closed capture stream."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


@pytest.fixture(scope="session", autouse=True)
def _bounded_test_websocket_receives():
    """Under the mutation bench (tests/support.py's BENCH_WAIT_S set): a receive on Starlette's
    in-process test websocket waits at most that long, then fails the test. There a mutant that
    sends nothing (no state stream, no close frame) would hold its test until mutmut's own timeout,
    several times longer. Other runs keep Starlette's unbounded receive."""
    from support import BENCH_WAIT_S as wait_s

    if wait_s is None:
        yield
        return
    import anyio
    from starlette.testclient import WebSocketTestSession

    def receive(self: WebSocketTestSession):
        async def within():
            with anyio.fail_after(wait_s):
                return await self._send_rx.receive()  # what WebSocketTestSession.receive awaits, unbounded

        try:
            return self.portal.call(within)
        except TimeoutError:
            raise AssertionError(f"no message on the test websocket within {wait_s} s") from None

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(WebSocketTestSession, "receive", receive)
        yield
