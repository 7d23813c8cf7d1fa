"""The study runner's safety and its hold on every view, in process (a recording link, the real
3D view on loopback): a participant's trial is prepared with the robot stopped before it is put
at the route's start, and a view that connects or reloads during a camera-locked trial comes up
in the locked mode. (tests/test_study.py runs whole sessions against the simulator.)"""

from __future__ import annotations

import asyncio
import pathlib
import threading

import pytest

from peers.viser_viewer import watch
from rf.links.base import VelocityCommand
from study_support import study_runtime
from support import RecordingLink, wait_for


class PlacingLink(RecordingLink):
    """A recording link that can put the robot down (as the simulator can), logging both in order."""

    def __init__(self) -> None:
        super().__init__()
        self.log: list[tuple[str, object]] = []

    def send_velocity(self, command: VelocityCommand) -> None:
        super().send_velocity(command)
        self.log.append(("command", command))

    def place_at_route_start(self, route: str) -> float:
        self.log.append(("place", route))
        return 0.0  # the link's time of the move

    def route_start(self, route: str) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)


def serve(tmp_path: pathlib.Path, with_viewer: bool):
    link = PlacingLink()
    with study_runtime(tmp_path, link, with_viewer) as runtime:
        yield runtime, link


@pytest.fixture
def study(tmp_path):
    yield from serve(tmp_path, with_viewer=False)


@pytest.fixture
def study_with_view(tmp_path):
    yield from serve(tmp_path, with_viewer=True)


def test_selecting_a_participant_stops_the_robot_before_it_is_placed(study) -> None:
    runtime, link = study
    lease = runtime.arbiter.acquire_lease("pytest")
    runtime.arbiter.set_velocity(lease.lease_id, 0.05, 0.0, 0.5)
    runtime.arbiter.tick()
    assert not link.log[-1][1].is_zero  # driving
    runtime.study.select_participant(1)
    places = [i for i, (kind, _) in enumerate(link.log) if kind == "place"]
    assert len(places) == 1, link.log
    before = [c for kind, c in link.log[:places[0]] if kind == "command"]
    assert before[-1].is_zero, link.log  # stopped first ...
    assert runtime.arbiter.state().command.is_zero  # ... and nothing left to resume
    runtime.arbiter.tick()
    assert link.log[-1][1].is_zero


def test_a_view_connecting_during_a_camera_locked_trial_comes_up_locked(study_with_view) -> None:
    runtime, _ = study_with_view
    participant = next(p + 1 for p, trials in enumerate(runtime.study.sessions)
                       if runtime.study.design.conditions[trials[0].condition].camera == "follow")
    runtime.study.select_participant(participant)
    viewer = runtime.viewer
    assert viewer.camera_lock == "follow"
    url = f"ws://127.0.0.1:{runtime.config.server.viser_port}"
    for _ in ("first", "reload"):
        seen: list[list[str]] = []

        def locked() -> bool:  # the view's set-up (twin, dropdown, lock) runs on viser's connect callback
            seen.append([view.mode for view in viewer.clients().values()])
            return seen[-1] == ["follow"]

        async def check() -> None:
            await asyncio.to_thread(wait_for, lambda: viewer.clients(), 10.0, "the view connected")
            await asyncio.to_thread(wait_for, locked, 5.0, "the view in the locked mode")
            # Its set-up returned (locking set the dropdown, whose own callback sets the mode again):
            # the view's camera can still be set from another thread.
            (client_id,) = viewer.clients()
            again = threading.Thread(target=viewer.set_camera_mode, args=(client_id, "follow"), daemon=True)
            again.start()
            again.join(5.0)
            assert not again.is_alive(), "setting the locked view's camera hangs"

        asyncio.run(watch(url, 1.0, on_open=check, gate=viewer.relay_gate))
        assert seen[-1] == ["follow"], seen[-5:]
        wait_for(lambda: not viewer.clients(), what="the view gone")
