"""The audit log: every call that affects how the robot drives, with who made it and from where.

Records go to the `rf.audit` logger at INFO (lease acquire/release, REST drive, console drive
start/stop, stop, e-stop, e-stop reset, caps), each carrying `audit` (the action), `client`
(host:port of the caller) and `holder` (the lease holder's label, when there is one) as record
attributes, so `rf serve --log-json FILE` writes them as JSON keys an incident can be rebuilt from.
Refused calls are recorded too, with `outcome`. An e-stop and its reset are credited to the client
that sent them: `holder` is the sender's own lease label (a reset by the driver, a press from the
driver's socket) or none, and an e-stop press names the lease holder apart (`lease_holder`).
"""

from __future__ import annotations

import logging
from typing import Any

from starlette.requests import HTTPConnection

audit_log = logging.getLogger("rf.audit")


def client_of(conn: HTTPConnection) -> str:
    """`host:port` of the peer (the proxy's, behind a reverse proxy)."""
    return f"{conn.client.host}:{conn.client.port}" if conn.client else "unknown"


def record(conn: HTTPConnection, action: str, holder: str | None, outcome: str = "ok", **details: Any) -> None:
    """Log one drive-affecting call (`action` e.g. "lease.acquire") by `holder` from `conn`'s peer."""
    client = client_of(conn)
    shown = "".join(f" {k}={v}" for k, v in details.items())
    audit_log.info("%s %s by %s from %s%s", action, outcome, holder or "-", client, shown,
                   extra={"audit": action, "client": client, "holder": holder, "outcome": outcome, **details})  # fmt: skip
