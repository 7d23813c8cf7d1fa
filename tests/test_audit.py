"""The audit log: each drive-affecting call over REST and the teleop websocket, with client and holder."""

from __future__ import annotations

import asyncio
import json
import logging
import time

import pytest
import websockets

from rf.config import parse_config
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import wait_for
from test_server_api import REPO, SIM_CONFIG


@pytest.fixture
def served():
    s = ThreadedServer(Runtime(parse_config(SIM_CONFIG, REPO / "configs"), with_viewer=False),
                       AuthPolicy(None, loopback=True))  # fmt: skip
    yield s
    s.close()


def audited(caplog: pytest.LogCaptureFixture) -> list[tuple[str, str, str | None]]:
    rows = []
    for r in caplog.records:
        if r.name == "rf.audit":
            assert r.client.startswith("127.0.0.1:"), r.client
            rows.append((r.audit, r.outcome.split(":")[0], r.holder))
    return rows


def test_rest_calls_are_audited(served, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")
    http = served.http
    lease = http.post("/api/v1/lease/acquire", json={"holder": "night-shift"}).json()["lease_id"]
    assert http.post("/api/v1/lease/acquire", json={"holder": "intruder"}).status_code == 409
    http.post("/api/v1/drive", json={"lease_id": lease, "linear_mps": 0.02, "angular_rps": 0.0, "lifetime_s": 0.2})
    http.post("/api/v1/drive", json={"lease_id": "forged", "linear_mps": 0.02, "angular_rps": 0.0, "lifetime_s": 0.2})
    http.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.03, "max_angular_rps": 0.4})
    http.post("/api/v1/stop")
    http.post("/api/v1/estop", json={"reason": "cable"})
    http.post("/api/v1/estop/reset")  # not the driver's: refused
    http.post("/api/v1/estop/reset", json={"lease_id": lease})
    http.post("/api/v1/lease/release", json={"lease_id": lease})
    assert audited(caplog) == [
        ("lease.acquire", "ok", "night-shift"),
        ("lease.acquire", "refused", "intruder"),
        ("drive", "ok", "night-shift"),
        ("drive", "refused", "night-shift"),
        ("caps", "ok", "night-shift"),
        ("stop", "ok", "night-shift"),
        ("estop", "ok", None),  # a REST press presents no lease: credited to its sender alone
        ("estop.reset", "refused", None),
        ("estop.reset", "ok", "night-shift"),
        ("lease.release", "ok", "night-shift"),
    ]
    drive = next(r for r in caplog.records if getattr(r, "audit", None) == "drive")
    assert (drive.linear_mps, drive.angular_rps, drive.lifetime_s) == (0.02, 0.0, 0.2)


def test_console_driving_is_audited_at_its_edges(served, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="rf.audit")

    async def console() -> None:
        async with websockets.connect(served.ws_url) as ws:
            reader = asyncio.create_task(_drain(ws))
            await ws.send(json.dumps({"type": "acquire", "holder": "console-1"}))
            for seq, deadman in enumerate([True] * 10 + [False] * 3 + [True] * 3):
                await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                          "linear": 0.5, "angular": 0.0, "deadman": deadman}))  # fmt: skip
                await asyncio.sleep(1 / 30)
            await ws.send(json.dumps({"type": "estop"}))
            await asyncio.sleep(0.1)
            reader.cancel()
        # closing the connection while holding the lease: released and recorded

    asyncio.run(console())
    wait_for(lambda: ("lease.release", "client gone", "console-1") in audited(caplog), 5.0, "the release on close")
    assert audited(caplog) == [
        ("lease.acquire", "ok", "console-1"),
        ("drive.start", "ok", "console-1"),
        ("drive.stop", "ok", "console-1"),
        ("drive.start", "ok", "console-1"),
        ("estop", "ok", "console-1"),
        ("drive.stop", "ok", "console-1"),
        ("lease.release", "client gone", "console-1"),
    ]


async def _drain(ws) -> None:
    async for _ in ws:
        pass
