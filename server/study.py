"""`StudyRunner`: runs a study's trials on a served robot, one participant at a time.

```
select participant ─► "ready": the next trial's condition enforced (layers, camera locked, caps),
                      robot stopped (sim: put down at the route's start), no goal shown
start              ─► "running": first goal shown, timer and recording started
last goal reached  ─► row written, recording closed ─► next trial "ready" (or "done")
abort(reason)      ─► row written as aborted with the reason ─► the same trial "ready" again
```

Task time is the paper's: from the moment the first goal indicator appears to the moment the
robot reaches the last goal (the goal tracker's route start and finish, wall clock). Collisions
(the simulator's events) and e-stops (the arbiter's) are counted during the trial; path length
and speeds come from odometry.
"""

from __future__ import annotations

import dataclasses
import datetime
import csv
import logging
import threading
import time

import numpy as np

from rf.links.base import LinkEvent, Odometry
from rf.study.assignment import Trial, assign
from rf.study.design import StudyDesign, StudyError
from rf.study.results import TrialResult, append_row
from server.goals import GoalStatus

log = logging.getLogger(__name__)


@dataclasses.dataclass
class _Running:
    trial: Trial
    started_s: float
    recording: str
    collisions: int = 0
    estops: int = 0
    path_length_m: float = 0.0
    speeds: list[float] = dataclasses.field(default_factory=list)
    last_xy: np.ndarray | None = None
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
        self.phase = "idle"  # idle | ready | running | done
        self._running: _Running | None = None
        self._unsubscribe: list = []
        self.last_result: TrialResult | None = None

    # ------------------------------------------------------------------ queries
    @property
    def trial(self) -> Trial | None:
        """The trial ready or running now."""
        if self.participant is None or self.phase not in ("ready", "running"):
            return None
        return self.sessions[self.participant - 1][self._position]

    def status(self) -> dict:
        with self._lock:
            trial = self.trial
            return {
                "study": self.design.name, "participants": self.design.participants, "phase": self.phase,
                "participant": self.participant, "trial": dataclasses.asdict(trial) if trial else None,
                "condition": self.design.conditions[trial.condition].model_dump() if trial else None,
                "elapsed_s": (time.time() - self._running.started_s) if self._running else None,
                "results": str(self.results_path),
                "last_result": self.last_result.model_dump() if self.last_result else None,
            }

    # ------------------------------------------------------------------ actions
    def select_participant(self, participant: int) -> dict:
        """Make `participant` (1-based) current and prepare their first trial not yet completed."""
        with self._lock:
            if self.phase == "running":
                raise StudyError("a trial is running: finish or abort it first")
            if not 1 <= participant <= self.design.participants:
                raise StudyError(f"participant must be 1..{self.design.participants}, not {participant}")
            done = self._completed_positions(f"P{participant:02d}")
            remaining = [k for k in range(len(self.sessions[participant - 1])) if k + 1 not in done]
            self.participant = participant
            if not remaining:
                self.phase = "done"
                if self._runtime.viewer is not None:
                    self._runtime.viewer.lock_camera(None)
                return self.status()
            self._position = remaining[0]
            self._prepare()
            return self.status()

    def start(self) -> dict:
        """Show the first goal and start the timer and the trial's recording."""
        rt = self._runtime
        with self._lock:
            if self.phase != "ready":
                raise StudyError(f"no trial is ready to start (phase {self.phase}); choose a participant")
            trial = self.trial
            stem = f"{self.design.name}_P{trial.participant:02d}_t{trial.position}_{trial.condition}_{trial.route}"
            stem += datetime.datetime.now(datetime.timezone.utc).strftime("_%Y%m%dT%H%M%S%f")  # an abort and restart in one second get two files
            recording = ""
            if rt.recording.status() is None:  # an operator's own recording keeps running instead
                recording = str(rt.recording.start(stem, self.design.results_dir, metadata={
                    "study": self.design.name, "participant": f"P{trial.participant:02d}",
                    "position": trial.position, "condition": trial.condition, "route": trial.route}))
            self._running = _Running(trial, time.time(), recording)
            self._unsubscribe = [
                rt.link.odometry.subscribe(self._on_odometry),
                rt.link.events.subscribe(self._on_event),
                rt.arbiter.events.subscribe(self._on_event),
                rt.goals.changed.subscribe(self._on_goals),
            ]
            status = rt.goals.select(trial.route)  # the first goal appears: the paper's timer starts
            self._running.started_s = status.started_s or self._running.started_s
            select_route = getattr(rt.link, "select_route", None)  # the simulator times its own goals too
            if select_route is not None:
                select_route(trial.route)
            self.phase = "running"
            log.info("study %s: P%02d trial %d (%s, route %s) started", self.design.name, trial.participant,
                     trial.position, trial.condition, trial.route)
            return self.status()

    def abort(self, reason: str) -> dict:
        """Stop the running trial, log it as aborted with `reason`; the same trial is ready again."""
        with self._lock:
            if self.phase != "running" or self._running is None:
                raise StudyError("no trial is running")
            self._end("aborted", reason)
            self._prepare()
            return self.status()

    # ------------------------------------------------------------------ internals
    def _completed_positions(self, participant: str) -> set[int]:
        if not self.results_path.is_file():
            return set()
        with open(self.results_path, newline="") as f:
            return {int(r["order_index"]) for r in csv.DictReader(f)
                    if r["participant"] == participant and r["status"] == "completed"}

    def _prepare(self) -> None:
        """Enforce the trial's condition and put the robot at its start; no goal shown yet."""
        rt, trial = self._runtime, self.sessions[self.participant - 1][self._position]
        condition = self.design.conditions[trial.condition]
        rt.arbiter.stop()
        rt.arbiter.set_caps(condition.max_linear_mps, condition.max_angular_rps)
        if rt.viewer is not None:
            for name, visible in condition.layers.items():
                rt.viewer.set_layer(name, visible)
            rt.viewer.lock_camera(condition.camera)
        rt.goals.select(None)
        place = getattr(rt.link, "place_at_route_start", None)  # a real robot is carried there by hand
        if place is not None:
            place(trial.route)
        self.phase = "ready"

    def _on_odometry(self, odom: Odometry) -> None:
        running = self._running
        if running is None:
            return
        xy = (self._runtime.T_world_odom @ odom.T_odom_base).translation()[:2]
        if running.last_xy is not None:
            running.path_length_m += float(np.hypot(*(xy - running.last_xy)))
        running.last_xy = xy
        running.speeds.append(abs(odom.linear_mps))

    def _on_event(self, event: LinkEvent) -> None:
        running = self._running
        if running is None:
            return
        if event.kind == "collision":
            running.collisions += 1
        elif event.kind == "estop":
            running.estops += 1

    def _on_goals(self, status: GoalStatus) -> None:
        running = self._running
        if running is None or running.finishing or status.finished_s is None or status.active_route != running.trial.route:
            return
        running.finishing = True
        # Closing the recording joins its writer: not on the link's odometry thread.
        threading.Thread(target=self._complete, name="study-trial-end", daemon=True).start()

    def _complete(self) -> None:
        with self._lock:
            if self.phase != "running":
                return
            self._end("completed", "")
            self._position += 1
            if self._position < len(self.sessions[self.participant - 1]):
                self._prepare()
            else:
                self.phase = "done"
                if self._runtime.viewer is not None:
                    self._runtime.viewer.lock_camera(None)

    def _end(self, status: str, reason: str) -> None:
        rt, running = self._runtime, self._running
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = []
        self._running = None
        rt.arbiter.stop()
        goals = rt.goals.status()
        end_s = goals.finished_s if status == "completed" and goals.finished_s else time.time()
        reached = [e.stamp_s for e in goals.events if e.kind == "goal_reached" and e.stamp_s >= running.started_s]
        marks = [running.started_s] + reached
        splits = [b - a for a, b in zip(marks, marks[1:])]
        if running.recording:
            rt.recording.stop()
        trial = running.trial
        speeds = running.speeds or [0.0]
        result = TrialResult(
            participant=f"P{trial.participant:02d}", trial_id=f"P{trial.participant:02d}-{trial.position}",
            order_index=trial.position, condition=trial.condition, route=trial.route, status=status,
            abort_reason=reason, start_time_utc=_utc(running.started_s), end_time_utc=_utc(end_s),
            task_time_s=(end_s - running.started_s) if status == "completed" else None, splits_s=splits,
            collisions=running.collisions, estops=running.estops, path_length_m=running.path_length_m,
            mean_speed_mps=float(np.mean(speeds)), max_speed_mps=float(np.max(speeds)), recording=running.recording,
        )
        append_row(self.results_path, result, self._goal_count)
        rt.goals.select(None)
        self.last_result = result
        log.info("study %s: %s %s in %s s", self.design.name, result.trial_id, status,
                 "-" if result.task_time_s is None else f"{result.task_time_s:.1f}")
