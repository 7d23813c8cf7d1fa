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


def test_a_view_connecting_during_a_camera_locked_trial_comes_up_locked(study_with_view, recwarn) -> None:
    """...and once: the connect and the dropdown's own callback both set the locked mode, and each
    swapped the view's twin for the cut one, removing the same meshes twice."""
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
    removed_twice = [str(w.message) for w in recwarn if "already removed node" in str(w.message)]
    assert not removed_twice, removed_twice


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


class ReportingPlacingLink(PlacingLink):
    """A placing link whose odometry reports the robot at its new place (as the simulator's does
    soon after a move), so a prepare does not wait out PLACE_TIMEOUT_S for a first sample."""

    def select_route(self, route: str) -> None:  # the simulator times the study's goals too
        self.log.append(("timed", route))

    def route_start(self, route: str) -> tuple[float, float, float]:
        import viser.transforms as vtf

        from rf.links.base import Odometry

        self.odometry.publish(Odometry(1.0, vtf.SE3.identity()))  # after the move (its time: 0.0)
        return super().route_start(route)


@pytest.fixture
def quick_study(tmp_path):
    with study_runtime(tmp_path, ReportingPlacingLink(), False) as runtime:
        yield runtime


@pytest.mark.parametrize("practice", [False, True])
def test_a_trial_records_to_the_results_dir_under_its_own_name_unless_an_operator_records(quick_study,
                                                                                          practice) -> None:
    import re

    from rf.record.reader import Recording
    from server.study import StudyError

    runtime = quick_study
    runner = runtime.study
    phases = []  # the study's phase whenever the arbiter sends (the start state's stop)
    runtime.arbiter.sent.subscribe(lambda _: phases.append(runner.phase))
    runner.select_participant(1)
    assert phases and set(phases) == {"preparing"}  # selecting moves the robot to the start too
    with pytest.raises(StudyError, match="^no trial is running$"):  # ready, not started
        runner.abort("too soon")
    trial = runner.trial
    phases.clear()
    assert runner.start(practice=practice)["phase"] == "running" and runner.phase == "running"
    assert phases and set(phases) == {"preparing"}  # the robot is moved with the trial not ready
    # The start state, noted with the condition it enforces; the route shown and timed by the link.
    condition = runner.design.conditions[trial.condition]
    noted = [e for e in runtime.events if e.kind == "trial_start_state"][-1]
    assert noted.message == (f"P01 trial {trial.position}{' (practice)' if practice else ''}: {trial.condition} on "
                             f"route {trial.route} from its start")
    assert noted.data == {
        "condition": trial.condition, "route": trial.route, "camera": condition.camera, "layers": condition.layers,
        "max_linear_mps": condition.max_linear_mps, "max_angular_rps": condition.max_angular_rps,
        "pose_world": list(runtime.pose_2d() or ()), "practice": practice, "redo": False,
        "sim_backlog_dropped_s": runner.backlog_dropped_s}
    assert runtime.goals.status().active_route == trial.route and runtime.link.log[-1] == ("timed", trial.route)
    telemetry = runner.telemetry()
    assert telemetry["phase"] == "running" and telemetry["route"] == trial.route and telemetry["practice"] is practice
    path = pathlib.Path(runtime.recording.status()["path"])
    stem = f"{runner.design.name}_P01_t{trial.position}_{trial.condition}_{trial.route}" + ("_practice" if practice else "")
    assert path.parent == runner.design.results_dir and re.fullmatch(re.escape(stem) + r"_\d{8}T\d{12}\.mcap", path.name)
    runner.abort("test over")
    assert runner.phase == "ready"
    # The aborted trial's row: who, which trial, why, no task time (it did not finish), its file.
    import csv

    with open(runner.results_path, newline="") as f:
        row = list(csv.DictReader(f))[-1]
    assert {k: row[k] for k in ("participant", "trial_id", "order_index", "condition", "route", "status", "practice",
                                "redo", "abort_reason", "task_time_s", "task_time_wall_s", "recording")} == {
        "participant": "P01", "trial_id": f"P01-{trial.position}", "order_index": str(trial.position),
        "condition": trial.condition, "route": trial.route, "status": "aborted", "practice": str(practice),
        "redo": "False", "abort_reason": "test over", "task_time_s": "", "task_time_wall_s": "", "recording": str(path)}
    assert runner.last_result.status == "aborted" and runner.trial == trial  # the same trial ready again
    with pytest.raises(StudyError, match="^no trial is running$"):  # nothing runs once aborted
        runner.abort("again")
    runtime.recording.stop()
    expected = {"study": runner.design.name, "participant": "P01", "position": str(trial.position),
                "condition": trial.condition, "route": trial.route, "practice": str(practice), "redo": "False"}
    metadata = Recording(path).metadata()
    assert {k: metadata.get(k) for k in expected} == expected
    # An operator's recording already running is kept: the trial writes no file of its own.
    own = runtime.recording.start("operator", runner.design.results_dir)
    runner.start(practice=practice)
    assert pathlib.Path(runtime.recording.status()["path"]) == own
    runner.abort("test over")
