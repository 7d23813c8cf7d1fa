"""The drive lease: one operator drives at a time, everyone else watches.

A lease is a random id handed to the client that acquired it; every drive input carries it back.
The lease expires when its holder goes quiet for `timeout_s` (a closed laptop must not keep the
robot to itself). Not thread-safe on its own: the `TeleopArbiter` calls it under its lock.
"""

from __future__ import annotations

import dataclasses
import secrets


class LeaseError(RuntimeError):
    """A drive request whose lease is missing, unknown, expired, or held by someone else."""


@dataclasses.dataclass
class Lease:
    lease_id: str
    holder: str  # a label the client chose, shown to the others
    last_seen_s: float  # arbiter clock


class LeaseManager:
    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._lease: Lease | None = None

    def current(self, now_s: float) -> Lease | None:
        """The live lease, dropping it first if its holder has been quiet too long."""
        if self._lease is not None and now_s - self._lease.last_seen_s > self.timeout_s:
            self._lease = None
        return self._lease

    def acquire(self, holder: str, now_s: float) -> Lease:
        lease = self.current(now_s)
        if lease is not None:
            raise LeaseError(f"the drive lease is held by {lease.holder!r}; wait for it to be released")
        self._lease = Lease(secrets.token_urlsafe(16), holder, now_s)
        return self._lease

    def check(self, lease_id: str | None, now_s: float) -> Lease:
        """The lease `lease_id` names, refreshed; raises `LeaseError` if it is not the live one."""
        lease = self.current(now_s)
        if lease is None:
            raise LeaseError("no drive lease is held: acquire one first (POST /api/v1/lease/acquire)")
        if lease_id is None or not _same_id(lease_id, lease.lease_id):
            raise LeaseError(f"the drive lease is held by {lease.holder!r}, not by this client")
        lease.last_seen_s = now_s
        return lease

    def release(self, lease_id: str, now_s: float) -> bool:
        """Drop the lease if `lease_id` holds it; True when it did."""
        lease = self.current(now_s)
        if lease is not None and _same_id(lease_id, lease.lease_id):
            self._lease = None
            return True
        return False


def _same_id(presented: str, lease_id: str) -> bool:
    """Constant-time comparison of the UTF-8 bytes: `compare_digest` on `str` refuses non-ASCII
    text with a TypeError, which a client could use to turn a refusal into a server error."""
    return secrets.compare_digest(presented.encode("utf-8", "surrogatepass"), lease_id.encode("utf-8"))
