"""What a link's state changes write to the log: one INFO line per change, not one per retry.

A robot that stays unreachable is retried every few seconds (rosbridge: 0.25 s doubling to 3 s);
the status (and the console) shows each attempt's wait, the log says "disconnected" once and again
only when the state or the reason changes. Shutting down says "closed (was …)", never "closed closed".
"""

from __future__ import annotations

import logging
import socket

import pytest

from rf.frames import camera_mount
from rf.links.rosbridge import RosbridgeLink, RosbridgeLinkConfig
from rf.sim.config import SimLinkConfig
from rf.sim.link import SimLink
from support import wait_for

LOGGER = "rf.links.base"


def refused_url() -> str:
    """A loopback port with nobody listening (bound, then released)."""
    with socket.create_server(("127.0.0.1", 0)) as s:
        return f"ws://127.0.0.1:{s.getsockname()[1]}"


def test_an_unreachable_robot_is_one_info_line_then_one_per_change(caplog: pytest.LogCaptureFixture) -> None:
    link = RosbridgeLink(RosbridgeLinkConfig(url=refused_url(), reconnect_min_s=0.05, reconnect_max_s=0.2))
    attempts = []
    link.status_changed.subscribe(lambda status: attempts.append(status.detail))
    with caplog.at_level(logging.DEBUG, logger=LOGGER):
        link.start()
        try:
            wait_for(lambda: sum("retrying in" in d for d in attempts) >= 5, 30, "five refused attempts")
            assert len({d for d in attempts if "retrying in" in d}) >= 2  # the status shows each wait
        finally:
            link.close()
    lines = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == LOGGER]
    info = [m for level, m in lines if level == logging.INFO]
    assert sum(": disconnected (" in m for m in info) == 1, info
    assert sum(": disconnected (" in m for level, m in lines if level == logging.DEBUG) >= 4, lines
    assert info[-1].startswith("link RosbridgeLink: closed (was ws://127.0.0.1:"), info
    assert not any("closed closed" in m or "closed (closed" in m for _, m in lines), lines


def test_the_simulator_stopping_says_so_once(caplog: pytest.LogCaptureFixture) -> None:
    link = SimLink(SimLinkConfig(manual_step=True, camera={"enabled": False}), camera_mount(0.08, 0.0, 0.16))
    with caplog.at_level(logging.INFO, logger=LOGGER):
        link.start()
        link.close()
    said = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert said == ["link SimLink: connected (simulator)", "link SimLink: closed (simulator stopped)"], said
