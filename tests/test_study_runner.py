"""The study runner's safety and its hold on every view, in process (a recording link, the real
3D view on loopback): a participant's trial is prepared with the robot stopped before it is put
at the route's start, and a view that connects or reloads during a camera-locked trial comes up
in the locked mode; and, against the real simulator, a trial's collision is counted in its row.
With a link clock and the goal tracker's wall clock set by the test: what a completed trial's row
says (task times, splits, counts), a participant's session to 'done', a start that fails, a finish
or a sample racing an abort. (tests/test_study.py runs whole sessions against the simulator.)"""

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
    assert pathlib.Path(runtime.recording.status()["path"]) == own  # still running after the trial
    with open(runner.results_path, newline="") as f:
        assert list(csv.DictReader(f))[-1]["recording"] == ""


class ClockedLink(ReportingPlacingLink):
    """A reporting placing link with the simulator's `now_s`: the link clock (the goal tracker's and
    the runner's) is the test's `clock_s`. `place_error`: what putting the robot down raises."""

    def __init__(self) -> None:
        super().__init__()
        self.clock_s = 0.0
        self.place_error: Exception | None = None

    def now_s(self) -> float:
        return self.clock_s

    def place_at_route_start(self, route: str) -> float:
        if self.place_error is not None:
            raise self.place_error
        return super().place_at_route_start(route)


class WallClock:
    """Stands in for server.goals' `time` module: the goal tracker's wall clock is the test's `now_s`."""

    def __init__(self, now_s: float) -> None:
        self.now_s = now_s

    def time(self) -> float:
        return self.now_s


@pytest.fixture
def timed_study(tmp_path, monkeypatch):
    """(runtime, link, wall): the study over a ClockedLink, the goal tracker's wall clock at 1000 s."""
    import server.goals

    wall = WallClock(1000.0)
    monkeypatch.setattr(server.goals, "time", wall)
    link = ClockedLink()
    with study_runtime(tmp_path, link, False) as runtime:
        yield runtime, link, wall


def reach_goals(runtime, stamps_link_s, wall=None, walls_s=()) -> None:
    """The robot reaches the running trial's goals in turn at `stamps_link_s` (and, given, the
    tracker's wall clock at `walls_s`), as the runtime feeds the tracker from odometry."""
    route = runtime.study.trial.route
    goals = runtime.goals.status().routes[route]
    assert len(stamps_link_s) == len(goals)
    for k, ((x_m, y_m), stamp_s) in enumerate(zip(goals, stamps_link_s)):
        if walls_s:
            wall.now_s = walls_s[k]
        runtime.goals.update(x_m, y_m, stamp_s)


def ended(runner) -> None:
    """Wait for the trial's end (written on its own thread, under the runner's lock)."""
    wait_for(lambda: runner.status()["phase"] != "running", what="the trial's end")


def rows(runner) -> list[dict]:
    import csv

    with open(runner.results_path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_completed_trial_s_row_times_it_by_the_goal_tracker_in_link_and_wall_clocks(timed_study) -> None:
    """Task time: the first goal shown (the tracker's route start) to the last reached (its finish),
    not the trial's start state before it nor the link's clock when the row is written; splits per
    goal; what happened during the trial counted; the next trial ready, the recording closed."""
    import numpy as np
    import viser.transforms as vtf

    from rf.links.base import LinkEvent, Odometry

    runtime, link, wall = timed_study
    runner = runtime.study
    runner.select_participant(1)
    trial = runner.trial
    link.clock_s = 10.0
    # The link's clock moves on between the start state (noted) and the first goal shown.
    runtime.server_events.subscribe(
        lambda e: setattr(link, "clock_s", 10.25) if e.kind == "trial_start_state" else None)
    runner.start()
    # During the trial: odometry 5 m apart at 0.1 and 0.4 m/s (backwards), two collisions, one
    # e-stop by the driver and one by someone else.
    link.odometry.publish(Odometry(10.5, vtf.SE3.identity(), 0.1))
    link.odometry.publish(Odometry(11.0, vtf.SE3.from_translation(np.array([3.0, 4.0, 0.0])), -0.4))
    for wall_name in ("wall_a", "wall_b"):
        link.events.publish(LinkEvent(0.0, "collision", f"bumped {wall_name}"))
    runtime.arbiter.estop("the driver's", by_driver=True)
    runtime.arbiter.estop("a passer-by's", by_driver=False)
    runtime.arbiter.reset_estop()
    link.clock_s = 30.0  # the link's now when the row is written: not the finish
    reach_goals(runtime, (12.25, 15.75, 19.25), wall, (1010.0, 1020.0, 1042.5))
    ended(runner)
    (row,) = rows(runner)
    assert {k: row[k] for k in (
        "participant", "trial_id", "order_index", "status", "practice", "redo", "abort_reason", "start_time_utc",
        "end_time_utc", "task_time_s", "task_time_wall_s", "split_T1_s", "split_T2_s", "split_T3_s", "collisions",
        "estops", "estops_driveby", "path_length_m", "mean_speed_mps", "max_speed_mps")} == {
        "participant": "P01", "trial_id": f"P01-{trial.position}", "order_index": str(trial.position),
        "status": "completed", "practice": "False", "redo": "False", "abort_reason": "",
        "start_time_utc": "1970-01-01T00:16:40.000+00:00", "end_time_utc": "1970-01-01T00:17:22.500+00:00",
        "task_time_s": "9.0000", "task_time_wall_s": "42.5000",  # 19.25 − 10.25 s; 1042.5 − 1000 s
        "split_T1_s": "2.000", "split_T2_s": "3.500", "split_T3_s": "3.500",
        "collisions": "2", "estops": "1", "estops_driveby": "1",
        "path_length_m": "5.0000", "mean_speed_mps": "0.2500", "max_speed_mps": "0.4000"}
    assert runner.last_result.task_time_s == 9.0
    assert runner.phase == "ready" and runner.trial == runner.sessions[0][1]  # the participant's next trial
    assert runtime.recording.status() is None and row["recording"]  # its own recording, closed
    assert runtime.goals.status().active_route is None  # no goal shown until the next start


def test_a_participant_s_session_skips_completed_trials_until_done(timed_study) -> None:
    """Selecting a participant again readies their first trial not completed (other participants'
    rows and practice runs do not count); a goal reached at the route's start instant is its
    trial's (split 0), earlier trials' goals are not; after the last trial the participant is done
    with no trial locked; a redo of a completed trial is marked."""
    runtime, link, _ = timed_study
    runner = runtime.study

    def run(start_link_s: float, first_goal_s: float, practice: bool = False) -> dict:
        link.clock_s = start_link_s
        runner.start(practice=practice)
        reach_goals(runtime, (first_goal_s, first_goal_s + 1.0, first_goal_s + 2.5))
        ended(runner)
        return rows(runner)[-1]

    runner.select_participant(1)
    run(100.0, 101.0)
    assert runner.trial.position == 2
    runner.select_participant(2)
    assert runner.trial == runner.sessions[1][0]  # P01's completed trial is not P02's
    runner.select_participant(1)
    assert runner.trial == runner.sessions[0][1]
    practice = run(200.0, 201.0, practice=True)
    assert (practice["practice"], practice["status"], practice["order_index"]) == ("True", "completed", "2")
    assert runner.trial.position == 2  # the real trial of the condition comes next
    runner.select_participant(1)
    assert runner.trial.position == 2  # a completed practice run is not a completed trial
    second = run(300.0, 300.0)
    assert (second["task_time_s"], second["split_T1_s"], second["split_T2_s"], second["split_T3_s"]) == (
        "2.5000", "0.000", "1.000", "1.500")
    assert (second["mean_speed_mps"], second["max_speed_mps"], second["path_length_m"]) == (
        "0.0000", "0.0000", "0.0000")  # no odometry during the trial
    run(400.0, 401.0)
    assert runner.phase == "done" and runner.trial is None and runner.lock_reason() is None
    assert runner.telemetry()["condition"] is None and runner.camera_lock is None
    runner.select_participant(1)
    assert runner.phase == "done" and runner.trial is None
    assert [(r["order_index"], r["status"], r["practice"]) for r in rows(runner)] == [
        ("1", "completed", "False"), ("2", "completed", "True"), ("2", "completed", "False"),
        ("3", "completed", "False")]
    runner.redo(1, 2)
    redo = run(500.0, 501.0)
    assert (redo["order_index"], redo["status"], redo["redo"]) == ("2", "completed", "True")
    assert runner.phase == "done"


def test_a_trial_aborted_and_started_again_as_its_last_goal_is_reached_is_not_ended_by_that_finish(
        timed_study) -> None:
    """The finish's end runs on its own thread; an abort and a new start can take the runner first
    (the experimenter's requests). That end must leave the new run alone (it had completed it at
    once, timed to the link's now)."""
    runtime, link, _ = timed_study
    runner = runtime.study
    runner.select_participant(1)
    link.clock_s = 100.0
    runner.start()
    with runner._lock:  # held here, the finish's end waits while the abort and the start run
        reach_goals(runtime, (101.0, 102.0, 103.0))
        ends = [t for t in threading.enumerate() if t.name == "study-trial-end"]
        assert ends
        runner.abort("restarted")
        runner.start()
    for end in ends:
        end.join(5.0)
        assert not end.is_alive()
    assert [(r["order_index"], r["status"]) for r in rows(runner)] == [("1", "aborted")]
    assert runner.phase == "running" and runner.trial.position == 1
    runner.abort("test over")


def test_a_start_refused_or_failing_leaves_the_trial_ready(timed_study) -> None:
    from rf.links.base import LinkDown
    from server.study import StudyError

    runtime, link, _ = timed_study
    runner = runtime.study
    with pytest.raises(StudyError, match=r"^no trial is ready to start \(phase idle\); choose a participant$"):
        runner.start()
    runner.select_participant(1)
    trial = runner.trial
    link.place_error = LinkDown("the simulator is closed")
    with pytest.raises(LinkDown):
        runner.start()
    assert runner.phase == "ready" and runner.trial == trial and runtime.recording.status() is None
    link.place_error = None
    runner.start()
    assert runner.phase == "running" and runner.trial == trial
    runner.abort("test over")


def test_a_trial_s_recording_is_named_by_its_utc_start_whatever_the_local_zone(quick_study, monkeypatch) -> None:
    import datetime
    import re
    import time

    runner = quick_study.study
    runner.select_participant(1)
    try:
        with monkeypatch.context() as m:
            m.setenv("TZ", "UTC-14")  # POSIX: local time 14 h ahead of UTC
            time.tzset()
            before = datetime.datetime.now(datetime.timezone.utc)
            runner.start()
            after = datetime.datetime.now(datetime.timezone.utc)
    finally:
        time.tzset()
    name = pathlib.Path(quick_study.recording.status()["path"]).name
    stamp = datetime.datetime.strptime(re.search(r"_(\d{8}T\d{12})\.mcap$", name).group(1), "%Y%m%dT%H%M%S%f")
    assert before <= stamp.replace(tzinfo=datetime.timezone.utc) <= after, name
    runner.abort("test over")


def test_a_route_named_empty_is_refused_at_load() -> None:
    """The goal tracker takes a falsy route for none: "" would be shown but never timed (the trial's
    task time starts at the tracker's route start)."""
    from pydantic import ValidationError

    from rf.goals import GoalsConfig

    with pytest.raises(ValidationError, match="at least 1 character"):
        GoalsConfig(routes={"": [{"x_m": 0.0, "y_m": 0.0}]})
    assert list(GoalsConfig(routes={"A": [{"x_m": 0.0, "y_m": 0.0}]}).routes) == ["A"]


def test_an_odometry_sample_in_flight_as_the_trial_is_aborted_is_dropped_quietly(timed_study, caplog) -> None:
    """The link hands a sample to its listeners in turn, and the experimenter's abort can land
    between two of them (here: from the listener before the runner's): the runner's listener then
    finds no trial, neither failing nor counting the sample into the aborted trial's row."""
    import logging

    import numpy as np
    import viser.transforms as vtf

    from rf.links.base import Odometry

    runtime, link, _ = timed_study
    runner = runtime.study
    runner.select_participant(1)
    link.odometry.subscribe(lambda odom: runner.abort("aborted mid-sample") if odom.stamp_s == 50.0 else None)
    runner.start()  # its listeners come after the one above
    link.odometry.publish(Odometry(49.0, vtf.SE3.identity()))
    with caplog.at_level(logging.ERROR):
        link.odometry.publish(Odometry(50.0, vtf.SE3.from_translation(np.array([1.0, 0.0, 0.0])), 0.3))
    assert not [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    row = rows(runner)[-1]
    assert (row["status"], row["abort_reason"], row["path_length_m"], row["max_speed_mps"]) == (
        "aborted", "aborted mid-sample", "0.0000", "0.0000")
    assert runner.phase == "ready"
