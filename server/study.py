"""`StudyRunner`: runs a study's trials on a served robot, one participant at a time.

```
select participant ─► "ready": the next trial's condition enforced (layers, camera locked, caps),
                      robot stopped (sim: put down at the route's start), no goal shown
start              ─► the known start state again (robot stopped and placed, localiser reset to
                      that pose, layers/camera/caps set, trail cleared), then "running": the
                      trial's recording starts, the first goal is shown, the timer starts
last goal reached  ─► row written, recording closed ─► next trial "ready" (or "done")
abort(reason)      ─► row written as aborted with the reason ─► the same trial "ready" again
start(practice)    ─► the ready trial's condition as a practice run: a row marked practice, the
                      same trial ready again afterwards (never counted in the summary)
redo(participant, position) ─► a completed trial ready again; its new row is marked redo and
                      the summary takes the last completed run
```

From "ready" to the trial's end the condition is locked on every surface: a layer, caps, route
or camera change (REST, the console, the XR page) is refused with the reason (409) and logged as
an event, which the trial's recording holds. While a drive lease is held, study actions are the
driver's (its lease id).

Task time is the paper's: from the moment the first goal indicator appears to the moment the
robot reaches the last goal, in the link's clock (the goal tracker's route start and finish; the
simulator's time when simulated: its time is the robot's), with the wall time beside it.
Collisions (the simulator's events) and the driver's e-stops are counted during the trial (e-stops
from anyone else are logged as drive-by and counted apart); path length and speeds come from
odometry.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import logging
import threading
import time

import numpy as np
import viser.transforms as vtf

from rf.frames import se2_to_se3
from rf.links.base import LinkEvent, Odometry
from rf.study.assignment import Trial, assign
from rf.study.design import StudyDesign, StudyError
from rf.study.results import TrialResult, append_row
from server.goals import GoalStatus

log = logging.getLogger(__name__)

LOCKED_PHASES = ("preparing", "ready", "running")
STOPPED_MPS, STOPPED_RPS = 0.005, 0.02  # odometry this slow counts as standing still
PLACE_TIMEOUT_S = 3.0  # for the first odometry sample after the robot is put down


class StudyLocked(StudyError):
    """A change the running trial's condition forbids, or a study action from someone not driving."""


@dataclasses.dataclass
class _Running:
    trial: Trial
    started_s: float  # link clock
    started_wall_s: float
    recording: str
    practice: bool
    redo: bool
    collisions: int = 0
    estops: int = 0
    estops_driveby: int = 0
    path_length_m: float = 0.0
    speeds: list[float] = dataclasses.field(default_factory=list)
    last_odom_xy: np.ndarray | None = None
    finishing: bool = False


def _utc(t_s: float) -> str:
    return datetime.datetime.fromtimestamp(t_s, datetime.timezone.utc).isoformat(timespec="milliseconds")


class StudyRunner:
    def __init__(self, runtime, design: StudyDesign) -> None:
        self._runtime = runtime
        self.design = design
        teleop = runtime.config.teleop
        for name, c in design.conditions.items():
            if c.max_linear_mps > teleop.max_linear_mps or c.max_angular_rps > teleop.max_angular_rps:
                raise StudyError(
                    f"condition {name}'s caps ({c.max_linear_mps} m/s, {c.max_angular_rps} rad/s) exceed the "
                    f"server's teleop caps ({teleop.max_linear_mps}, {teleop.max_angular_rps}): raise those first"
                )
        known = set(runtime.goals.status().routes)
        missing = [r for r in design.routes if r not in known]
        if missing:
            raise StudyError(f"the study's routes {missing} are not among the server's goal routes {sorted(known)}")
        self.sessions = assign(design.participants, list(design.conditions), design.routes)
        self.results_path = design.results_dir / "results.csv"
        self._goal_count = max(len(runtime.goals.status().routes[r]) for r in design.routes)
        self._lock = threading.RLock()
        self.participant: int | None = None
        self._position = 0  # index into the participant's session
        self.phase = "idle"  # idle | preparing | ready | running | done
        self._redo = False  # the ready trial repeats a completed one
        self._running: _Running | None = None
        self._unsubscribe: list = []
        self.last_result: TrialResult | None = None
        self.start_errors_m: list[float] = []  # shown − true position at each trial's start (sim)
        self.backlog_dropped_s = 0.0  # the simulator's catching-up given up at the last start state

    # ------------------------------------------------------------------ queries
    @property
    def trial(self) -> Trial | None:
        """The trial ready or running now."""
        if self.participant is None or self.phase not in LOCKED_PHASES:
            return None
        return self.sessions[self.participant - 1][self._position]

    @property
    def camera_lock(self) -> str | None:
        """The camera mode the ready or running trial's condition fixes (None: no trial)."""
        trial = self.trial
        return self.design.conditions[trial.condition].camera if trial else None

    def lock_reason(self) -> str | None:
        """Why the view, caps, camera and route cannot change now (None: they can)."""
        with self._lock:
            trial = self.trial
            if trial is None:
                return None
            return (f"study {self.design.name}: P{trial.participant:02d} trial {trial.position} "
                    f"({trial.condition} on route {trial.route}) is {self.phase}; its condition fixes the "
                    "layers, speed caps, camera and route until the trial ends")

    def refuse_if_locked(self, what: str, who: str | None) -> None:
        """Raise `StudyLocked` (and log the attempt as an event) when a trial's condition holds."""
        reason = self.lock_reason()
        if reason is not None:
            self._refuse(f"{what} refused: {reason}", what, who)

    def check_driver(self, lease_id: str | None, action: str, who: str | None) -> None:
        """While a drive lease is held, study actions are its holder's."""
        arbiter = self._runtime.arbiter
        holder = arbiter.lease_holder
        if holder is not None and (lease_id is None or not arbiter.holds_lease(lease_id)):
            self._refuse(f"study {action} refused: {holder} holds the drive lease and study actions are the "
                         "driver's (send its lease_id)", f"study.{action}", who)

    def _refuse(self, message: str, what: str, who: str | None) -> None:
        self._runtime.note("study_refused", message, level=logging.WARNING, what=what, by=who or "unknown")
        raise StudyLocked(message)

    def telemetry(self) -> dict | None:
        """The `study` field of the telemetry state (contract 2); None when no study is served."""
        with self._lock:
            trial = self.trial
            goals = self._runtime.goals.status()
            running = self._running
            route = trial.route if trial else None
            return {
                "study": self.design.name, "participant": self.participant,
                "condition": trial.condition if trial else None, "phase": self.phase, "route": route,
                "goal_index": goals.next_index if running and goals.active_route == route else None,
                "goals_total": len(goals.routes[route]) if route else None,
                "trial_id": f"P{trial.participant:02d}-{trial.position}" if trial else None,
                "practice": bool(running and running.practice),
                "lock_reason": self.lock_reason(),
            }

    def status(self) -> dict:
        with self._lock:
            trial = self.trial
            running = self._running
            return {
                "study": self.design.name, "participants": self.design.participants, "phase": self.phase,
                "participant": self.participant, "trial": dataclasses.asdict(trial) if trial else None,
                "condition": self.design.conditions[trial.condition].model_dump() if trial else None,
                "elapsed_s": (time.time() - running.started_wall_s) if running else None,
                "practice": bool(running and running.practice), "redo": self._redo,
                "results": str(self.results_path),
                "last_result": self.last_result.model_dump() if self.last_result else None,
            }

    # ------------------------------------------------------------------ actions
    def select_participant(self, participant: int) -> dict:
        """Make `participant` (1-based) current and prepare their first trial not yet completed."""
        with self._lock:
            self._check_participant(participant)
            done = self._completed_positions(f"P{participant:02d}")
            remaining = [k for k in range(len(self.sessions[participant - 1])) if k + 1 not in done]
            self.participant = participant
            self._redo = False
            if not remaining:
                self.phase = "done"
                self._unlock()
                return self.status()
            self._position = remaining[0]
            self._prepare()
            return self.status()

    def redo(self, participant: int, position: int) -> dict:
        """Make a trial ready again, completed or not (the experimenter's call, logged); its new
        row is marked `redo` and the summary takes the last completed run."""
        with self._lock:
            self._check_participant(participant)
            session = self.sessions[participant - 1]
            if not 1 <= position <= len(session):
                raise StudyError(f"position must be 1..{len(session)}, not {position}")
            self.participant, self._position = participant, position - 1
            self._redo = (position in self._completed_positions(f"P{participant:02d}"))
            self._prepare()
            trial = self.trial
            self._runtime.note("trial_redo", f"P{participant:02d} trial {position} ({trial.condition} on route "
                               f"{trial.route}) made ready again" + (" (it was completed)" if self._redo else ""),
                               participant=participant, position=position, completed_before=self._redo)
            return self.status()

    def _check_participant(self, participant: int) -> None:
        if self.phase == "running":
            raise StudyError("a trial is running: finish or abort it first")
        if not 1 <= participant <= self.design.participants:
            raise StudyError(f"participant must be 1..{self.design.participants}, not {participant}")

    def start(self, practice: bool = False) -> dict:
        """From the known start state: the trial's recording, then the first goal and the timer.
        `practice`: the same trial as a practice run (logged, marked, never in the summary)."""
        rt = self._runtime
        with self._lock:
            if self.phase != "ready":
                raise StudyError(f"no trial is ready to start (phase {self.phase}); choose a participant")
            trial = self.trial
            self.phase = "preparing"
            try:
                self._enter_start_state(trial)
            finally:
                self.phase = "ready"
            stem = f"{self.design.name}_P{trial.participant:02d}_t{trial.position}_{trial.condition}_{trial.route}"
            stem += "_practice" if practice else ""
            stem += datetime.datetime.now(datetime.timezone.utc).strftime("_%Y%m%dT%H%M%S%f")  # an abort and restart in one second get two files
            recording = ""
            if rt.recording.status() is None:  # an operator's own recording keeps running instead
                recording = str(rt.recording.start(stem, self.design.results_dir, metadata={
                    "study": self.design.name, "participant": f"P{trial.participant:02d}",
                    "position": trial.position, "condition": trial.condition, "route": trial.route,
                    "practice": practice, "redo": self._redo}))
            condition = self.design.conditions[trial.condition]
            rt.note("trial_start_state", f"P{trial.participant:02d} trial {trial.position}"
                    f"{' (practice)' if practice else ''}: {trial.condition} on route {trial.route} from its start",
                    condition=trial.condition, route=trial.route, camera=condition.camera, layers=condition.layers,
                    max_linear_mps=condition.max_linear_mps, max_angular_rps=condition.max_angular_rps,
                    pose_world=list(rt.pose_2d() or ()), practice=practice, redo=self._redo,
                    sim_backlog_dropped_s=self.backlog_dropped_s)
            status = rt.goals.select(trial.route)  # the first goal appears: the paper's timer starts
            select_route = getattr(rt.link, "select_route", None)  # the simulator times its own goals too
            if select_route is not None:
                select_route(trial.route)
            self._running = _Running(trial, status.started_s, status.started_wall_s, recording, practice, self._redo)
            # From here (the robot stands stopped at the route's start): its odometry, collisions,
            # e-stops and goals reached are the trial's.
            self._unsubscribe = [
                rt.link.odometry.subscribe(self._on_odometry),
                rt.link.events.subscribe(self._on_event),
                rt.arbiter.events.subscribe(self._on_event),
                rt.goals.changed.subscribe(self._on_goals),
            ]
            self.phase = "running"
            log.info("study %s: P%02d trial %d (%s, route %s)%s started", self.design.name, trial.participant,
                     trial.position, trial.condition, trial.route, " practice" if practice else "")
            return self.status()

    def abort(self, reason: str) -> dict:
        """Stop the running trial, log it as aborted with `reason`; the same trial is ready again."""
        with self._lock:
            if self.phase != "running" or self._running is None:
                raise StudyError("no trial is running")
            self._end("aborted", reason)
            self._prepare()
            return self.status()

    # ------------------------------------------------------------------ start state
    def _prepare(self) -> None:
        """Enforce the trial's condition and put the robot at its start; no goal shown yet."""
        self.phase = "preparing"  # the robot is being moved: not a trial's pose any more
        self._enter_start_state(self.sessions[self.participant - 1][self._position])
        self.phase = "ready"

    def _enter_start_state(self, trial: Trial) -> None:
        """The trial's known start: robot stopped, then placed (sim; a real one is carried there by
        hand), the localiser reset to that pose, the condition's caps/layers/camera set, no goal
        shown, the trail cleared."""
        rt = self._runtime
        condition = self.design.conditions[trial.condition]
        rt.arbiter.stop()
        self._wait_stopped()
        rt.arbiter.set_caps(condition.max_linear_mps, condition.max_angular_rps)
        if rt.viewer is not None:
            rt.viewer.update_view(dict(condition.layers))
            rt.viewer.lock_camera(condition.camera)
        rt.goals.select(None)
        self._place(trial.route)
        drop_backlog = getattr(rt.link, "drop_backlog", None)  # the simulator: no catching up during a trial
        if drop_backlog is not None:
            dropped_s = self.backlog_dropped_s = drop_backlog()
            if dropped_s > 0.1:
                rt.note("sim_backlog_dropped", f"the simulator was {dropped_s:.1f} s behind the wall clock; the trial "
                        "runs at its speed from here instead of catching up", level=logging.WARNING,
                        dropped_s=dropped_s)
        if rt.viewer is not None:
            rt.viewer.clear_trail()
        error = rt.shown_pose_error_m()
        if error is not None:
            self.start_errors_m.append(error)

    def _wait_stopped(self, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            latest = self._runtime.poses.latest()
            if latest is None or (abs(latest.linear_mps) < STOPPED_MPS and abs(latest.angular_rps) < STOPPED_RPS):
                return
            time.sleep(0.02)
        log.warning("study: the robot still reports motion %.1f s after the stop; placing it anyway", timeout_s)

    def _place(self, route: str) -> None:
        """Put the robot at `route`'s start and the localiser's map → odom where that makes the
        shown pose the start pose: T_world_odom = T_world_start · T_odom_base⁻¹ of the first
        odometry sample taken there (frames captured before it are not registered)."""
        rt = self._runtime
        place = getattr(rt.link, "place_at_route_start", None)
        T_world_start: vtf.SE3 | None = None
        sample: Odometry | None = None
        if place is not None:
            after = threading.Event()
            placed_at: list[float] = []
            seen: list[Odometry] = []

            def on_odometry(odom: Odometry) -> None:
                if placed_at and odom.stamp_s > placed_at[0]:
                    seen.append(odom)
                    after.set()

            unsubscribe = rt.link.odometry.subscribe(on_odometry)
            try:
                placed_at.append(place(route))
                x, y, yaw = rt.link.route_start(route)
                T_world_start = se2_to_se3(x, y, yaw)
                if not after.wait(PLACE_TIMEOUT_S):
                    log.warning("study: no odometry within %.0f s of placing the robot", PLACE_TIMEOUT_S)
            finally:
                unsubscribe()
            sample = seen[0] if seen else None
        if T_world_start is None or sample is None:  # a real robot: carried to the start pose by hand
            rt.localiser.reset()
            return
        rt.localiser.reset(T_world_start @ sample.T_odom_base.inverse(), not_before_s=sample.stamp_s)

    def _unlock(self) -> None:
        if self._runtime.viewer is not None:
            self._runtime.viewer.lock_camera(None)

    # ------------------------------------------------------------------ during a trial
    def _completed_positions(self, participant: str) -> set[int]:
        if not self.results_path.is_file():
            return set()
        with open(self.results_path, newline="") as f:
            return {int(r["order_index"]) for r in csv.DictReader(f)
                    if r["participant"] == participant and r["status"] == "completed"
                    and r.get("practice", "False") != "True"}

    def _on_odometry(self, odom: Odometry) -> None:
        running = self._running
        if running is None:
            return
        xy = odom.T_odom_base.translation()[:2]  # odometry: the localiser's corrections are not distance
        if running.last_odom_xy is not None:
            running.path_length_m += float(np.hypot(*(xy - running.last_odom_xy)))
        running.last_odom_xy = xy
        running.speeds.append(abs(odom.linear_mps))

    def _on_event(self, event: LinkEvent) -> None:
        running = self._running
        if running is None:
            return
        if event.kind == "collision":
            running.collisions += 1
        elif event.kind == "estop":
            if event.data.get("by_driver"):
                running.estops += 1
            else:
                running.estops_driveby += 1
                self._runtime.note("estop_driveby", f"an e-stop not from the driver during the trial ({event.message}); "
                                   "not counted as the participant's", level=logging.WARNING)

    def _on_goals(self, status: GoalStatus) -> None:
        running = self._running
        if running is None or running.finishing or status.finished_s is None or status.active_route != running.trial.route:
            return
        running.finishing = True
        # Closing the recording joins its writer: not on the link's odometry thread.
        threading.Thread(target=self._complete, args=(running,), name="study-trial-end", daemon=True).start()

    def _complete(self, running: _Running) -> None:
        with self._lock:
            if self._running is not running:  # aborted before this got the lock (and maybe started again)
                return
            practice = running.practice
            self._end("completed", "")
            if practice:  # the real trial of this condition comes next
                self._prepare()
                return
            self._redo = False
            done = self._completed_positions(f"P{self.participant:02d}")
            remaining = [k for k in range(len(self.sessions[self.participant - 1])) if k + 1 not in done]
            if remaining:
                self._position = remaining[0]
                self._prepare()
            else:
                self.phase = "done"
                self._unlock()

    def _end(self, status: str, reason: str) -> None:
        rt, running = self._runtime, self._running
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = []
        self._running = None
        rt.arbiter.stop()
        goals = rt.goals.status()
        if status == "completed":  # the route's last goal reached (`_complete`): the goal tracker timed it
            task_time_s = goals.finished_s - running.started_s
            end_wall_s = goals.finished_wall_s
            task_time_wall_s = end_wall_s - running.started_wall_s
        else:
            task_time_s = task_time_wall_s = None
            end_wall_s = time.time()
        reached = [e.data["stamp_link_s"] for e in goals.events
                   if e.kind == "goal_reached" and e.data["stamp_link_s"] >= running.started_s]
        marks = [running.started_s] + reached
        splits = [b - a for a, b in zip(marks, marks[1:])]
        if running.recording:
            rt.recording.stop()
        trial = running.trial
        speeds = running.speeds or [0.0]
        result = TrialResult(
            participant=f"P{trial.participant:02d}", trial_id=f"P{trial.participant:02d}-{trial.position}",
            order_index=trial.position, condition=trial.condition, route=trial.route, status=status,
            practice=running.practice, redo=running.redo, abort_reason=reason,
            start_time_utc=_utc(running.started_wall_s), end_time_utc=_utc(end_wall_s),
            task_time_s=task_time_s, task_time_wall_s=task_time_wall_s,
            splits_s=splits, collisions=running.collisions, estops=running.estops,
            estops_driveby=running.estops_driveby, path_length_m=running.path_length_m,
            mean_speed_mps=float(np.mean(speeds)), max_speed_mps=float(np.max(speeds)), recording=running.recording,
        )
        append_row(self.results_path, result, self._goal_count)
        rt.goals.select(None)
        self.last_result = result
        log.info("study %s: %s %s%s in %s s", self.design.name, result.trial_id, status,
                 " (practice)" if running.practice else "",
                 "-" if result.task_time_s is None else f"{result.task_time_s:.1f}")
