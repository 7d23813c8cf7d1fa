"""The link's own stop under the arbiter: a moving command not renewed in time is followed by zero.

Defence in depth: the arbiter already zeroes a lapsed lease, but a robot that keeps its last
command forever (TurtleBot3's ROS 2 node, the OpenCR while its heartbeat beats) must not drive on
if the arbiter itself stalls. Each link records what it sent (`sent`) and polls `expired` from its
I/O loop; on True it writes zero, calls `reset()` and publishes `event()`.
"""

from __future__ import annotations

import time

from rf.links.base import LinkEvent, VelocityCommand


class CommandWatchdog:
    """Tracks when the last non-zero command went out; `timeout_ms=None` disables it."""

    def __init__(self, timeout_ms: int | None) -> None:
        self.timeout_ms = timeout_ms
        self._moving_since_s: float | None = None  # monotonic time of the last non-zero command sent

    def sent(self, command: VelocityCommand) -> None:
        """A command reached the robot (zero clears the watch)."""
        self._moving_since_s = None if command.is_zero else time.monotonic()

    def reset(self) -> None:
        """The robot was commanded zero by the link itself (connect, stop)."""
        self._moving_since_s = None

    def expired(self, now_s: float | None = None) -> bool:
        """True while the last moving command is older than the timeout (until `sent` or `reset`)."""
        moving_since, timeout_ms = self._moving_since_s, self.timeout_ms
        if moving_since is None or timeout_ms is None:
            return False
        return (time.monotonic() if now_s is None else now_s) - moving_since >= timeout_ms / 1000.0

    def event(self) -> LinkEvent:
        return LinkEvent(time.time(), "command_timeout", f"no velocity command for {self.timeout_ms} ms: commanded zero")
