"""`SessionRecorder`: one session into one MCAP file (or Foxglove live), by a thread of its own.

The `on_*` listeners are called from the link's I/O threads, the arbiter's thread and the fusion
worker; they only put the message on a queue and return. Commands, inputs, odometry and events go
on an unbounded queue and are never dropped (they are small and rare next to images); images and
clouds go on a bounded one and are dropped (and counted per topic) when the writer falls behind.
Encoding (PNG, JPEG, protobuf) happens on the writer thread.

The file is chunked (zstd) and every `flush_interval_s` the open chunk is closed and flushed to
the OS, so a process killed with SIGKILL leaves a file readable up to its last flushed chunk;
`close()` writes the summary and footer (a complete, indexed MCAP that seeks).
"""

from __future__ import annotations

import collections
import logging
import pathlib
import queue
import threading
import time
from typing import Any, Callable

import viser.transforms as vtf

from rf.fusion.live_cloud import LiveCloud
from rf.links.base import LinkEvent, LinkStatus, Odometry, RgbdFrame
from rf.record import channels as ch
from rf.record.config import RecordConfig
from rf.record.sinks import McapSink, Sink
from rf.robot.arbiter import DriveInput, SentCommand

log = logging.getLogger(__name__)


class SessionRecorder:
    """Messages of one session into a `Sink`; `path` names the MCAP file, or pass `sink` (Foxglove live)."""

    def __init__(
        self,
        path: pathlib.Path | None,
        config: RecordConfig,
        T_world_odom: vtf.SE3,
        T_base_camera: vtf.SE3,
        goal_radius_m: float = 0.1,
        metadata: dict[str, str] | None = None,
        clock: Callable[[], float] = time.time,
        sink: Sink | None = None,
    ) -> None:
        self.path = pathlib.Path(path) if path is not None else None
        self._sink = sink
        self.config = config
        self.T_world_odom = T_world_odom
        self.T_base_camera = T_base_camera
        self.goal_radius_m = goal_radius_m
        self._clock = clock
        self._metadata = dict(metadata or {})
        self._messages: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()  # never dropped
        self._frames: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=config.frame_queue)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()  # guards the counters below
        self._written: collections.Counter[str] = collections.Counter()
        self._dropped: collections.Counter[str] = collections.Counter()
        self._bytes: collections.Counter[str] = collections.Counter()
        self._rgbd_seen = 0
        self._clouds_seen = 0
        self._lease_holder: str | None = None
        self._goals: list[tuple[str, float, float, bool]] = []
        self._started_s: float | None = None
        self._stopped_s: float | None = None
        self._error: str | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ listeners (quick, thread-safe)
    def on_odometry(self, odom: Odometry) -> None:
        self._messages.put(("odometry", odom))
        self._wake.set()

    def on_sent(self, sent: SentCommand) -> None:
        self._messages.put(("command", (self._clock(), sent)))
        self._wake.set()

    def on_input(self, drive: DriveInput) -> None:
        self._messages.put(("input", (self._clock(), drive)))
        self._wake.set()

    def on_event(self, event: LinkEvent) -> None:
        self._messages.put(("event", event))
        self._wake.set()

    def on_link_status(self, status: LinkStatus) -> None:
        text = f"link {status.state.value}" + (f": {status.detail}" if status.detail else "")
        self.on_event(LinkEvent(self._clock(), "link", text, {"state": status.state.value}))

    def on_goals(self, goals: list[tuple[str, float, float, bool]]) -> None:
        """The goals to draw now: (name, x_m, y_m, reached) in the world."""
        self._messages.put(("goals", (self._clock(), list(goals))))
        self._wake.set()

    def on_rgbd(self, frame: RgbdFrame) -> None:
        self._rgbd_seen += 1  # one producer thread (the link's camera) calls this
        if (self._rgbd_seen - 1) % self.config.image_every_n == 0:
            self._put_frame(ch.DEPTH, frame)

    def on_cloud(self, cloud: LiveCloud) -> None:
        self._clouds_seen += 1  # one producer thread (the fusion worker)
        if (self._clouds_seen - 1) % self.config.cloud_every_n == 0:
            self._put_frame(ch.CLOUD, cloud)

    def _put_frame(self, topic: str, item: Any) -> None:
        try:
            self._frames.put_nowait((topic, item))
        except queue.Full:
            with self._lock:
                self._dropped[topic] += 1
            return
        self._wake.set()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._sink is None:
            self._sink = McapSink(self.path, self.config.chunk_size_bytes, self._metadata)
        self._started_s = self._clock()
        self._thread = threading.Thread(target=self._run, name="session-recorder", daemon=True)
        self._thread.start()
        log.info("recording to %s", self.path or type(self._sink).__name__)

    def close(self) -> dict:
        """Write what is queued, then the summary and footer; returns `stats()`."""
        if self._thread is None:
            return self.stats()
        self._stop.set()
        self._wake.set()
        self._thread.join()
        self._thread = None
        self._stopped_s = self._clock()
        try:
            self._sink.close()
        except Exception as exc:  # e.g. the disk filled up: the chunks written so far stay readable
            log.exception("closing recording %s failed", self.path)
            with self._lock:
                self._error = self._error or str(exc)
        log.info("recording %s closed: %s", self.path or type(self._sink).__name__, dict(self._written))
        return self.stats()

    def stats(self) -> dict:
        """Messages written and frames dropped per topic, bytes per topic (before compression)."""
        with self._lock:
            end_s = self._stopped_s if self._stopped_s is not None else self._clock()
            return {
                "path": str(self.path) if self.path is not None else None,
                "recording": self._thread is not None,
                "started_s": self._started_s,
                "duration_s": (end_s - self._started_s) if self._started_s is not None else 0.0,
                "written": dict(self._written),
                "dropped": dict(self._dropped),
                "bytes": dict(self._bytes),
                "error": self._error,
            }

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        last_flush_s = time.monotonic()
        last_scene_s = -1.0
        while True:
            self._wake.wait(timeout=0.1)
            self._wake.clear()
            stopping = self._stop.is_set()
            try:
                self._drain()
                now_s = time.monotonic()
                if now_s - last_scene_s >= 1.0:  # re-sent so a Foxglove seek finds the twin and goals
                    self._write_scene(self._clock())
                    last_scene_s = now_s
                if now_s - last_flush_s >= self.config.flush_interval_s:
                    self._sink.flush()
                    last_flush_s = now_s
            except Exception as exc:  # a full disk must not take the robot down; say so and stop writing
                log.exception("recording %s failed; no more messages are written", self.path)
                with self._lock:
                    self._error = str(exc)
                return
            if stopping:
                return

    def _drain(self) -> None:
        while True:
            try:
                kind, item = self._messages.get_nowait()
            except queue.Empty:
                break
            self._write_message(kind, item)
        # Frames after the small messages; one at a time so commands never wait behind a backlog.
        for _ in range(self.config.frame_queue):
            try:
                topic, item = self._frames.get_nowait()
            except queue.Empty:
                return
            self._write_frame(topic, item)
            if not self._messages.empty():
                return self._drain()

    def _write_message(self, kind: str, item: Any) -> None:
        if kind == "odometry":
            odom: Odometry = item
            self._proto(ch.ODOM, ch.odometry(odom), odom.stamp_s)
            self._proto(ch.TF, ch.transforms(odom, self.T_world_odom, self.T_base_camera), odom.stamp_s)
            self._proto(ch.ROBOT_POSE, ch.pose_in_world(odom.stamp_s, self.T_world_odom @ odom.T_odom_base), odom.stamp_s)
        elif kind == "command":
            t_s, sent = item
            self._json(ch.COMMAND, {
                "stamp_s": t_s, "linear_mps": sent.command.linear_mps, "angular_rps": sent.command.angular_rps,
                "reason": sent.reason, "seq": sent.source.seq if sent.source else None,
            }, t_s)
        elif kind == "input":
            t_s, drive = item
            self._json(ch.INPUT, {
                "stamp_s": t_s, "linear_mps": drive.linear_mps, "angular_rps": drive.angular_rps,
                "deadman": drive.deadman, "seq": drive.seq, "lease_holder": self._lease_holder,
            }, t_s)
        elif kind == "event":
            event: LinkEvent = item
            if event.kind == "lease_acquired":
                self._lease_holder = event.data.get("holder")
            elif event.kind == "lease_released":
                self._lease_holder = None
            self._proto(ch.EVENTS, ch.event_log(event), event.stamp_s)
        elif kind == "goals":
            t_s, self._goals = item
            self._write_scene(t_s)

    def _write_scene(self, t_s: float) -> None:
        self._proto(ch.SCENE, ch.scene_update(t_s, self._goals, self.goal_radius_m), t_s)

    def _write_frame(self, topic: str, item: Any) -> None:
        if topic == ch.CLOUD:
            cloud: LiveCloud = item
            self._proto(ch.CLOUD, ch.point_cloud(cloud), cloud.stamp_s)
            return
        frame: RgbdFrame = item
        t_s = frame.stamp_s
        # Calibration and colour first: a reader meeting the depth image has the rest of the frame.
        self._proto(ch.CALIBRATION, ch.calibration(t_s, frame.camera), t_s)
        if frame.color is not None:
            self._proto(ch.COLOR, ch.color_jpeg(t_s, frame.color, frame.color_order, self.config.jpeg_quality), t_s)
        self._proto(ch.DEPTH, ch.depth_png(t_s, frame.depth, frame.depth_scale_m), t_s)

    def _proto(self, topic: str, message: Any, t_s: float) -> None:
        self._count(topic, self._sink.write_proto(topic, message, ch.stamp_ns(t_s)))

    def _json(self, topic: str, payload: dict, t_s: float) -> None:
        name, schema = ch.JSON_SCHEMAS[topic]
        self._count(topic, self._sink.write_json(topic, name, schema, payload, ch.stamp_ns(t_s)))

    def _count(self, topic: str, size: int) -> None:
        with self._lock:
            self._written[topic] += 1
            self._bytes[topic] += size
