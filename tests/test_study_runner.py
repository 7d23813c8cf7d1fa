"""The study runner's safety and its hold on every view, in process (a recording link, the real
3D view on loopback): a participant's trial is prepared with the robot stopped before it is put
at the route's start, and a view that connects or reloads during a camera-locked trial comes up
in the locked mode; and, against the real simulator, a trial's collision is counted in its row.
(tests/test_study.py runs whole sessions against the simulator.)"""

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


def test_a_trial_in_which_the_simulated_robot_hits_a_wall_counts_the_collision(tmp_path) -> None:
    """The real simulator (its own threads, 4× speed) and the arbiter's thread: the driver enters
    the maze on route A, turns north and drives into wall_north; the aborted trial's row counts
    the simulator's collision event (and only while the trial runs: none before it)."""
    import csv

    import yaml

    from rf.config import parse_config
    from rf.frames import yaw_of
    from rf.study.design import load_study
    from server.runtime import Runtime
    from server.study import StudyRunner
    from study_support import REPO

    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "speed_factor": 4.0, "camera": {"enabled": False}},
        "scene": {"enabled": False}, "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "teleop": {"max_linear_mps": 0.22, "max_angular_rps": 2.0},
        "record": {"dir": str(tmp_path / "recordings")},
    }, REPO / "configs")
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    data["results_dir"] = str(tmp_path / "results")
    for condition in data["conditions"].values():  # quicker than the paper's caps, still capped
        condition["max_linear_mps"], condition["max_angular_rps"] = 0.2, 1.5
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(data))
    runtime = Runtime(config, with_viewer=False)
    link = runtime.link
    link.start()
    runtime.arbiter.start()
    runtime.study = StudyRunner(runtime, load_study(tmp_path / "study.yaml"))
    try:
        participant = next(p + 1 for p, trials in enumerate(runtime.study.sessions) if trials[0].route == "A")
        lease = runtime.arbiter.acquire_lease("pytest")
        runtime.study.select_participant(participant)
        runtime.study.start()
        collisions: list = []
        unsubscribe = link.events.subscribe(lambda e: collisions.append(e) if e.kind == "collision" else None)

        def drive_until(linear_mps: float, angular_rps: float, done, what: str) -> None:
            def step() -> bool:
                runtime.arbiter.set_velocity(lease.lease_id, linear_mps, angular_rps, 0.3)
                return done(link.true_pose())
            wait_for(step, timeout_s=60.0, what=what, poll_s=0.02)

        drive_until(0.2, 0.0, lambda T: T.translation()[0] > -0.6, "the robot inside the maze")
        assert not collisions, [e.message for e in collisions]
        drive_until(0.0, 1.5, lambda T: yaw_of(T) > 1.45, "the robot facing north")
        drive_until(0.2, 0.0, lambda _: bool(collisions), "the robot against wall_north")
        unsubscribe()
        assert "wall_north" in collisions[0].message
        runtime.study.abort("hit the wall")
    finally:
        runtime.recording.stop()
        runtime.arbiter.close()
        link.close()
    (row,) = list(csv.DictReader(open(runtime.study.results_path)))
    assert row["status"] == "aborted" and row["route"] == "A"
    assert int(row["collisions"]) == len(collisions) >= 1
