"""LeaseManager on its own: one holder, refreshed by use, expiring exactly `timeout_s` after the last."""

from __future__ import annotations

import pytest

from rf.robot.lease import LeaseError, LeaseManager


def test_acquire_hands_out_a_128_bit_id_and_refuses_a_second_holder() -> None:
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    assert lease.holder == "driver" and lease.last_seen_s == 100.0
    assert len(lease.lease_id) == 22  # secrets.token_urlsafe(16): 16 random bytes, base64url
    with pytest.raises(LeaseError, match=r"^the drive lease is held by 'driver'; wait for it to be released$"):
        leases.acquire("watcher", 101.0)
    assert leases.current(101.0) is lease


def test_ids_are_fresh_for_each_lease() -> None:
    leases = LeaseManager(3.0)
    ids = set()
    for k in range(20):
        lease = leases.acquire("driver", float(k))
        ids.add(lease.lease_id)
        assert leases.release(lease.lease_id, float(k))
    assert len(ids) == 20


def test_expires_only_after_more_than_timeout_s_of_silence() -> None:
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    assert leases.current(103.0) is lease  # exactly the timeout: still held
    assert leases.current(103.0 + 2**-40) is None  # past it: gone, and stays gone
    assert leases.current(100.0) is None
    assert leases.acquire("next", 103.5).holder == "next"


def test_check_refreshes_the_lease_it_names() -> None:
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    assert leases.check(lease.lease_id, 102.5) is lease and lease.last_seen_s == 102.5
    assert leases.current(105.5) is lease  # 3 s after the check, not after the acquire
    assert leases.current(105.6) is None


@pytest.mark.parametrize("wrong", [None, "", "not-the-lease"])
def test_check_refuses_another_id_and_does_not_refresh(wrong: str | None) -> None:
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    with pytest.raises(LeaseError, match=r"^the drive lease is held by 'driver', not by this client$"):
        leases.check(wrong, 102.0)
    assert lease.last_seen_s == 100.0


def test_check_without_a_live_lease_says_how_to_get_one() -> None:
    leases = LeaseManager(3.0)
    message = r"^no drive lease is held: acquire one first \(POST /api/v1/lease/acquire\)$"
    with pytest.raises(LeaseError, match=message):
        leases.check("anything", 1.0)
    lease = leases.acquire("driver", 10.0)
    with pytest.raises(LeaseError, match=message):
        leases.check(lease.lease_id, 20.0)  # expired


def test_release_needs_the_live_id() -> None:
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    assert leases.release("not-the-lease", 100.5) is False
    assert leases.current(100.5) is lease
    assert leases.release(lease.lease_id, 101.0) is True
    assert leases.current(101.0) is None
    assert leases.release(lease.lease_id, 101.0) is False  # once only


def test_an_expired_lease_cannot_be_released() -> None:
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    assert leases.release(lease.lease_id, 104.0) is False
    assert leases.current(104.0) is None


@pytest.mark.parametrize("presented", ["\ud800", "\ud800\u00e9", "é" * 22])
def test_an_id_that_is_not_ascii_is_refused_not_an_error(presented: str) -> None:
    """A lone surrogate (JSON "\\ud800") or non-ASCII text: a refusal, never a server error."""
    leases = LeaseManager(3.0)
    lease = leases.acquire("driver", 100.0)
    with pytest.raises(LeaseError, match="not by this client"):
        leases.check(presented, 100.5)
    assert leases.release(presented, 100.5) is False
    assert leases.current(100.5) is lease and lease.last_seen_s == 100.0
