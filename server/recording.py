"""Start and stop a session recording on a running `Runtime` (`rf serve --record`, REST, study trials).

One recording at a time. The recorder listens to the runtime's topics (odometry, camera frames,
fused clouds, arbiter commands/inputs/events, link status and events, goal changes) and only
queues; see `rf.record.recorder`.
"""

from __future__ import annotations

import datetime
import logging
import pathlib
import threading

from rf.record.recorder import SessionRecorder
from server.goals import GoalStatus

log = logging.getLogger(__name__)


class RecordingBusy(RuntimeError):
    """A recording is already running (stop it first)."""


class RecordingControl:
    def __init__(self, runtime) -> None:
        self._runtime = runtime
        self._lock = threading.Lock()
        self._recorder: SessionRecorder | None = None
        self._unsubscribe: list = []

    @property
    def default_dir(self) -> pathlib.Path:
        configured = self._runtime.config.record.dir
        base = self._runtime.config.base_dir
        return (base / configured) if configured is not None else pathlib.Path.cwd() / "recordings"

    def start(self, name: str | None = None, directory: pathlib.Path | None = None, metadata: dict | None = None) -> pathlib.Path:
        """Begin recording into `directory/<name>.mcap` (default: `session-<UTC time>`)."""
        rt = self._runtime
        with self._lock:
            if self._recorder is not None:
                raise RecordingBusy(f"already recording to {self._recorder.path}")
            stem = name or datetime.datetime.now(datetime.timezone.utc).strftime("session-%Y%m%d-%H%M%S-%f")
            path = (directory or self.default_dir) / f"{stem}.mcap"
            recorder = SessionRecorder(
                path, rt.config.record, rt.localiser.T_world_odom, rt.T_base_camera, rt.goals.radius_m,
                metadata={"link": rt.config.link.type, **{k: str(v) for k, v in (metadata or {}).items()}},
                link_clock=rt.link_now_s, on_failure=lambda message: rt.note("recorder_failed", message, logging.ERROR),
            )
            recorder.start()
            self._unsubscribe = attach(recorder, rt)
            self._recorder = recorder
            return path

    def stop(self) -> dict | None:
        """Finish the recording (summary and footer written); its stats, or None when none ran."""
        with self._lock:
            recorder, self._recorder = self._recorder, None
            for unsubscribe in self._unsubscribe:
                unsubscribe()
            self._unsubscribe = []
        if recorder is None:
            return None
        return recorder.close()

    def status(self) -> dict | None:
        """Stats of the running recording, or None."""
        recorder = self._recorder
        return recorder.stats() if recorder is not None else None


def attach(recorder: SessionRecorder, rt) -> list:
    """Subscribe `recorder` to everything the runtime publishes; returns the unsubscribers."""
    seen_s = [max((e.stamp_s for e in rt.goals.status().events), default=0.0)]

    def on_goals(status: GoalStatus) -> None:
        # The tracker's own events (route started, goal reached, route finished with its task
        # time) come with its status: log the ones not logged yet.
        for event in status.events:
            if event.stamp_s > seen_s[0]:
                recorder.on_event(event)
        seen_s[0] = max([seen_s[0]] + [e.stamp_s for e in status.events])
        recorder.on_goals(_goal_marks(status))

    unsubscribe = [
        rt.link.odometry.subscribe(recorder.on_odometry),
        rt.link.rgbd.subscribe(recorder.on_rgbd),
        rt.link.events.subscribe(recorder.on_link_event),
        rt.link.status_changed.subscribe(recorder.on_link_status),
        rt.fusion.clouds.subscribe(recorder.on_cloud),
        rt.arbiter.sent.subscribe(recorder.on_sent),
        rt.arbiter.targets.subscribe(recorder.on_input),
        rt.arbiter.events.subscribe(recorder.on_event),
        rt.server_events.subscribe(recorder.on_event),
        rt.goals.changed.subscribe(on_goals),
    ]
    recorder.on_goals(_goal_marks(rt.goals.status()))
    return unsubscribe


# Ports every browser refuses to connect to (the Fetch standard's "bad ports", those above 1023):
# foxglove-sdk's server checks no Origin, Host or token, so it listens on one of these, where no
# page can reach it, and Foxglove reaches it through the app (`server.routes.foxglove_proxy`).
BROWSER_BLOCKED_PORTS = (6665, 6666, 6667, 6668, 6669, 6679, 6697, 10080, 6566, 6000, 5060, 5061, 4190, 4045,
                         3659, 2049, 1723, 1720, 1719)


class FoxgloveLive:
    """The recording's channels served live over foxglove-sdk's websocket, on loopback behind
    `/api/v1/foxglove` (`record.foxglove_port`: the SDK's own port; 0 picks a browser-blocked one)."""

    def __init__(self, runtime) -> None:
        self._runtime = runtime
        self._recorder: SessionRecorder | None = None
        self._unsubscribe: list = []
        self.port: int | None = None  # the SDK's loopback port while serving

    def start(self, port: int) -> int:
        """Serve on 127.0.0.1:`port` (0: the first free port of `BROWSER_BLOCKED_PORTS`); returns the port."""
        from rf.record.sinks import FoxgloveLiveSink

        rt = self._runtime
        sink = None
        for candidate in BROWSER_BLOCKED_PORTS if port == 0 else (port,):
            try:
                sink = FoxgloveLiveSink("127.0.0.1", candidate)
                break
            except RuntimeError as exc:  # foxglove-sdk: the port is taken
                error = exc
        if sink is None:
            raise RuntimeError(f"Foxglove live: no free loopback port to listen on ({error})")
        if sink.port not in BROWSER_BLOCKED_PORTS:
            log.warning("Foxglove live: port %d is one a browser page can reach, and foxglove-sdk checks no Origin; "
                        "leave record.foxglove_port at 0", sink.port)
        self._recorder = SessionRecorder(None, rt.config.record, rt.localiser.T_world_odom, rt.T_base_camera,
                                         rt.goals.radius_m, sink=sink, link_clock=rt.link_now_s,
                                         on_failure=lambda message: rt.note("recorder_failed", message, logging.ERROR))
        self._recorder.start()
        self._unsubscribe = attach(self._recorder, rt)
        self.port = sink.port
        return sink.port

    def stop(self) -> None:
        self.port = None
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = []
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None


def _goal_marks(status: GoalStatus) -> list[tuple[str, float, float, bool]]:
    if status.active_route is None:
        return []
    goals = status.routes[status.active_route]
    return [(f"T{i + 1}", x, y, i < status.reached) for i, (x, y) in enumerate(goals)]
