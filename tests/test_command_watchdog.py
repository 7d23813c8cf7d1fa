"""CommandWatchdog: the link's own stop after a moving command that is not renewed in time."""

from __future__ import annotations

import types

import pytest

from rf.links import command_watchdog
from rf.links.base import VelocityCommand
from rf.links.command_watchdog import CommandWatchdog

MOVING = VelocityCommand(0.05, 0.0)


@pytest.fixture
def clock(monkeypatch):
    """A hand-driven monotonic clock for the module (seconds)."""
    now = types.SimpleNamespace(s=10.0)
    monkeypatch.setattr(command_watchdog, "time", types.SimpleNamespace(monotonic=lambda: now.s, time=lambda: 1e9))
    return now


def test_expires_exactly_at_the_timeout_after_a_moving_command(clock) -> None:
    watchdog = CommandWatchdog(250)
    watchdog.sent(MOVING)
    clock.s = 10.25 - 2**-20
    assert not watchdog.expired()
    clock.s = 10.25
    assert watchdog.expired()
    assert watchdog.expired()  # stays expired until the link acts on it


@pytest.mark.parametrize("command", [VelocityCommand(-0.05, 0.0), VelocityCommand(0.0, 0.3), VelocityCommand(0.0, -0.3)])
def test_any_non_zero_command_arms_it(clock, command: VelocityCommand) -> None:
    watchdog = CommandWatchdog(250)
    watchdog.sent(command)
    clock.s += 0.25
    assert watchdog.expired()


def test_an_explicit_now_is_used_instead_of_the_clock(clock) -> None:
    watchdog = CommandWatchdog(250)
    watchdog.sent(MOVING)
    assert watchdog.expired(now_s=10.25) and not watchdog.expired(now_s=10.2)
    clock.s = 20.0
    assert not watchdog.expired(now_s=10.2)


def test_each_moving_command_restarts_the_watch(clock) -> None:
    watchdog = CommandWatchdog(250)
    watchdog.sent(MOVING)
    clock.s = 10.2
    watchdog.sent(MOVING)
    clock.s = 10.4
    assert not watchdog.expired()
    clock.s = 10.45
    assert watchdog.expired()


def test_zero_and_reset_clear_the_watch(clock) -> None:
    watchdog = CommandWatchdog(250)
    watchdog.sent(MOVING)
    watchdog.sent(VelocityCommand.zero())
    clock.s += 5.0
    assert not watchdog.expired()
    watchdog.sent(MOVING)
    watchdog.reset()
    clock.s += 5.0
    assert not watchdog.expired()


def test_never_expires_before_any_command_or_when_disabled(clock) -> None:
    assert not CommandWatchdog(250).expired()
    disabled = CommandWatchdog(None)
    disabled.sent(MOVING)
    clock.s += 1e6
    assert not disabled.expired()


def test_event_names_the_timeout(clock) -> None:
    event = CommandWatchdog(300).event()
    assert event.kind == "command_timeout"
    assert event.message == "no velocity command for 300 ms: commanded zero"
    assert event.stamp_s == 1e9  # wall clock, like every link stamp
