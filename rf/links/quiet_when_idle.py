"""Which velocity commands a ROS link publishes: every moving one, then a few zeros, then nothing,
so the link never fights Nav2, teleop_twist_joy or twist_mux for cmd_vel while nobody drives.
Shared by the rosbridge and Zenoh links."""

from __future__ import annotations

import threading

from rf.links.base import VelocityCommand


class QuietWhenIdle:
    """Which commands to publish: every moving one, then `zero_count` zeros, then nothing.

    The link's own zeros (connect, reconnect, close, its command timeout) bypass this and call
    `quiet()`; thread-safe, since stops come from any thread.
    """

    def __init__(self, zero_count: int) -> None:
        self.zero_count = zero_count
        self._zeros_left = 0  # quiet from the start: the connect zero has been sent
        self._lock = threading.Lock()

    def should_publish(self, command: VelocityCommand) -> bool:
        with self._lock:
            if not command.is_zero:
                self._zeros_left = self.zero_count
                return True
            if self._zeros_left > 0:
                self._zeros_left -= 1
                return True
            return False

    def quiet(self) -> None:
        """The robot was just commanded zero by the link itself."""
        with self._lock:
            self._zeros_left = 0
