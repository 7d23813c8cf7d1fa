"""The 3D view's goal markers redrawn (a route picked, then another): each marker and its label
are removed once, the label first, so viser never warns of a node removed twice (removing a node
removes its children)."""

from __future__ import annotations

import warnings

from rf.config import parse_config
from server.runtime import Runtime
from server.threaded import free_port
from test_server_api import REPO, SIM_CONFIG


def test_redrawing_the_goals_removes_each_marker_once() -> None:
    runtime = Runtime(parse_config({**SIM_CONFIG, "server": {"viser_port": free_port()}}, REPO / "configs"),
                      with_viewer=True)
    try:
        runtime.viewer.start()
        routes = list(runtime.goals.status().routes)
        assert len(routes) >= 2
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for route in (routes[0], routes[1], None):
                runtime.goals.select(route)
        assert not [w for w in caught if "already removed" in str(w.message)], [str(w.message) for w in caught]
        assert runtime.viewer._goal_handles == []  # the last pick cleared the route
    finally:
        runtime.close()
