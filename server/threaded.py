"""Serve the app from a background thread on a free loopback port (tests, benchmarks, embedding)."""

from __future__ import annotations

import socket
import threading
import time

import httpx
import uvicorn

from server.app import uvicorn_config
from server.auth import AuthPolicy
from server.runtime import Runtime


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ThreadedServer:
    """uvicorn in a thread around `runtime` (started and closed by the app's lifespan)."""

    def __init__(self, runtime: Runtime, auth: AuthPolicy, start_timeout_s: float = 30.0) -> None:
        self.runtime = runtime
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        self.ws_url = f"ws://127.0.0.1:{port}/api/v1/teleop"
        self.server = uvicorn.Server(uvicorn_config(runtime, auth, host="127.0.0.1", port=port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, name="uvicorn", daemon=True)
        self.thread.start()
        deadline = time.monotonic() + start_timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the server did not start")
            time.sleep(0.05)
        # A JSON API client, as the console is: state-changing calls without a JSON content type are 415.
        self.http = httpx.Client(base_url=self.url, timeout=10, headers={"Content-Type": "application/json"})

    def close(self) -> None:
        self.http.close()
        self.server.should_exit = True
        self.thread.join(timeout=10)
