"""`rf serve` announces one URL, the console's: viser's own start-up panel (its port's URL, a 3D view
with none of the console's controls, reachable only through the relay) is not printed."""

from __future__ import annotations

import logging

import pytest

from rf.config import ViewerConfig
from rf.goals import GoalsConfig
from server.goals import GoalTracker
from server.threaded import free_port
from server.viewer.view import Viewer


def test_starting_the_view_prints_no_url_of_viser_s_own(capfd: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture) -> None:
    viewer = Viewer(ViewerConfig(), "127.0.0.1", free_port(), lambda: None, GoalTracker(GoalsConfig()), (0.08, 0.0, 0.16), 0.01)
    with caplog.at_level(logging.DEBUG, logger="server.viewer.view"):
        viewer.start()
        try:
            port = viewer.port
        finally:
            viewer.close()
    printed = capfd.readouterr()
    assert "http://" not in printed.out + printed.err and "ws://" not in printed.out + printed.err, printed
    assert any(f"viser on loopback port {port}" in r.getMessage() for r in caplog.records)  # kept, at DEBUG
