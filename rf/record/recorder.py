"""`SessionRecorder`: one session into one MCAP file (or Foxglove live), by a thread of its own.

The `on_*` listeners are called from the link's I/O threads, the arbiter's thread and the fusion
worker; they only put the message on a queue, with its receipt time, and return. Commands, inputs,
odometry and events go on an unbounded queue and are never dropped (they are small and rare next
to images); images and clouds go on a bounded one and are dropped (and counted per channel) when
the writer falls behind. Encoding (PNG, JPEG, protobuf) happens on the writer thread.

Two writer threads, loops (never a recursion), share the sink under a lock held only to hand over
bytes already encoded. The message writer writes the small messages as they come and, at each
deadline whatever arrives or not, closes and flushes the open chunk to the OS
(`flush_interval_s`) and each second writes a stats message (written and dropped per channel,
queue depths, flush intervals, data at risk, chunk sizes); nothing it does between two deadline
checks is bigger than one small message. The frame writer encodes (JPEG, PNG, point clouds: the
slow part, over a second a frame on a loaded machine) outside the lock, so neither flushes nor
odometry wait for a frame. A full frame queue drops its oldest frame, so a frame waits at most
`frame_queue` frames' time. (Before, one thread wrote frames between the deadline checks: in
`rf serve` beside busy loops, up to 1.1 s between flushes and 1.7 s at risk;
`bench/results/record_flush.json`.)

A process killed with SIGKILL leaves a file readable (with the `mcap` reader, or repaired with
`mcap recover`) up to its last flushed chunk. What a kill loses is measured as it happens: at each
flush, *at risk* is the receipt time from the chunk's oldest message to the flush, the writers'
lag included, for the small messages (`at_risk_s`) and the frames (`frame_at_risk_s`) apart.
`close()` writes the counts as the summary's `recorder` metadata, then the summary and footer (a
complete, indexed MCAP that seeks). A writer that fails says so (`on_failure`, the log) and both
stop writing (the listeners queue nothing more); the session goes on.

Clocks (see `rf.record.channels`): `log_time` is the receipt time (`clock`, the wall clock);
header stamps and `publish_time` are capture times in the link's clock (`link_clock`).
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

STATS_PERIOD_S = 1.0  # a stats message, the scene (twin, goals) and map → odom at least this often


class SessionRecorder:
    """Messages of one session into a `Sink`; `path` names the MCAP file, or pass `sink` (Foxglove live).

    `T_world_odom`: the localiser's map → odom correction, a transform or a callable giving the one
    in force now (written to /tf whenever it changes and each second). `clock` stamps receipt (log
    time, wall seconds); `link_clock` stamps what the server makes itself in the link's clock;
    `monotonic` paces flushes and stats (all three replaceable by a fake clock in tests).
    """

    def __init__(
        self,
        path: pathlib.Path | None,
        config: RecordConfig,
        T_world_odom: vtf.SE3 | Callable[[], vtf.SE3],
        T_base_camera: vtf.SE3,
        goal_radius_m: float = 0.1,
        metadata: dict[str, str] | None = None,
        clock: Callable[[], float] = time.time,
        sink: Sink | None = None,
        link_clock: Callable[[], float] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        on_failure: Callable[[str], None] | None = None,
    ) -> None:
        self.path = pathlib.Path(path) if path is not None else None
        self._sink = sink
        self.config = config
        self._T_world_odom = T_world_odom if callable(T_world_odom) else (lambda: T_world_odom)
        self.T_base_camera = T_base_camera
        self.goal_radius_m = goal_radius_m
        self._clock = clock
        self._link_clock = link_clock or clock
        self._monotonic = monotonic
        self._on_failure = on_failure
        self._metadata = dict(metadata or {})
        self._messages: queue.SimpleQueue[tuple[str, Any, float]] = queue.SimpleQueue()  # never dropped
        self._frames: queue.Queue[tuple[str, Any, float]] = queue.Queue(maxsize=config.frame_queue)
        self._stop = threading.Event()
        self._lock = threading.Lock()  # guards the counters below
        # The sink, the flush bookkeeping and the map -> odom written last: both writers hand over
        # encoded bytes under it and the message writer flushes under it (re-entrant: a periodic
        # write is several messages).
        self._sink_lock = threading.RLock()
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
        self._frame_thread: threading.Thread | None = None
        self._last_flush_s = self._last_periodic_s = 0.0
        # Receipt time of the oldest message / frame written since the last flush.
        self._oldest_unflushed_s: float | None = None
        self._oldest_unflushed_frame_s: float | None = None
        self.flush_intervals_s: list[float] = []  # between consecutive flushes that wrote a chunk
        self.at_risk_s: list[float] = []  # at each of those: receipt of its oldest message -> the flush (clock)
        self.frame_at_risk_s: list[float] = []  # the same for its oldest frame (flushes with a frame)
        self._reported_flushes = self._reported_at_risk = 0  # entries of the lists already in a stats message
        self.chunk_bytes: list[int] = []  # file bytes each of those flushes wrote
        self._written_T_world_odom: vtf.SE3 | None = None

    # ------------------------------------------------------------------ listeners (quick, thread-safe)
    def on_odometry(self, odom: Odometry) -> None:
        # With the correction in force now: what the operator sees with this sample, however late
        # the writer gets to it.
        self._put("odometry", (odom, self._T_world_odom()))

    def on_sent(self, sent: SentCommand) -> None:
        self._put("command", (self._link_clock(), sent))

    def on_input(self, drive: DriveInput) -> None:
        self._put("input", (self._link_clock(), drive))

    def on_event(self, event: LinkEvent) -> None:
        """An event the server made (arbiter, goals, study): stamped in the link's clock on receipt,
        or with its own `stamp_link_s` when it carries one (the goal tracker's)."""
        stamp_s = event.data.get("stamp_link_s") if isinstance(event.data.get("stamp_link_s"), float) else None
        self._put("event", (self._link_clock() if stamp_s is None else stamp_s, event))

    def on_link_event(self, event: LinkEvent) -> None:
        """An event of the link, stamped in its own clock."""
        self._put("event", (event.stamp_s, event))

    def on_link_status(self, status: LinkStatus) -> None:
        text = f"link {status.state.value}" + (f": {status.detail}" if status.detail else "")
        self.on_event(LinkEvent(self._clock(), "link", text, {"state": status.state.value}))

    def on_goals(self, goals: list[tuple[str, float, float, bool]]) -> None:
        """The goals to draw now: (name, x_m, y_m, reached) in the world."""
        self._put("goals", (self._link_clock(), list(goals)))

    def on_rgbd(self, frame: RgbdFrame) -> None:
        self._rgbd_seen += 1  # one producer thread (the link's camera) calls this
        if (self._rgbd_seen - 1) % self.config.image_every_n == 0:
            self._put_frame(ch.DEPTH, frame)

    def on_cloud(self, cloud: LiveCloud) -> None:
        self._clouds_seen += 1  # one producer thread (the fusion worker)
        if (self._clouds_seen - 1) % self.config.cloud_every_n == 0:
            self._put_frame(ch.CLOUD, cloud)

    def _put(self, kind: str, item: Any) -> None:
        if self._error is not None:  # no writer drains the unbounded queue any more: it would only grow
            return
        self._messages.put((kind, item, self._clock()))

    def _put_frame(self, topic: str, item: Any) -> None:
        if self._error is not None:
            return
        entry = (topic, item, self._clock())
        while True:
            try:
                self._frames.put_nowait(entry)
                return
            except queue.Full:  # the oldest goes: what is written stays at most `frame_queue` frames old
                try:
                    old_topic = self._frames.get_nowait()[0]
                except queue.Empty:
                    continue
                with self._lock:
                    self._dropped[old_topic] += 1

    # ------------------------------------------------------------------ lifecycle
    def start(self, thread: bool = True) -> None:
        """Open the sink and start the writer thread (`thread=False`: the caller runs `write_pending`)."""
        if self._sink is None:
            self._sink = McapSink(self.path, self.config.chunk_size_bytes, self._metadata)
        self._started_s = self._clock()
        self._last_flush_s = self._last_periodic_s = self._monotonic()
        if thread:
            self._thread = threading.Thread(target=self._run, name="session-recorder", daemon=True)
            self._frame_thread = threading.Thread(target=self._run_frames, name="session-recorder-frames", daemon=True)
            self._thread.start()
            self._frame_thread.start()
        log.info("recording to %s", self.path or type(self._sink).__name__)

    def close(self) -> dict:
        """Write what is queued, the counts as metadata, then the summary and footer; returns `stats()`."""
        if self._sink is None:
            return self.stats()
        self._stop.set()
        if self._thread is not None:
            self._frame_thread.join()
            self._thread.join()
            self._thread = self._frame_thread = None
        else:
            while self.write_pending() and not self._idle():
                pass
        self._stopped_s = self._clock()
        try:
            if self._error is None:
                self._sink.add_metadata("recorder", {k: str(v) for k, v in self._summary().items()})
            self._sink.close()
        except Exception as exc:  # e.g. the disk filled up: the chunks written so far stay readable
            self._fail(f"closing recording {self.path} failed: {exc}", exc_info=True)
        self._sink = None
        log.info("recording %s closed: written %s, dropped %s", self.path or "(live)", dict(self._written), dict(self._dropped))
        return self.stats()

    def stats(self) -> dict:
        """Messages written and frames dropped per channel, bytes per channel (before compression),
        the flushes' intervals and chunk sizes, and the error that stopped the writer, if any."""
        with self._lock:
            end_s = self._stopped_s if self._stopped_s is not None else self._clock()
            return {
                "path": str(self.path) if self.path is not None else None,
                "recording": self._sink is not None and self._error is None,
                "started_s": self._started_s,
                "duration_s": (end_s - self._started_s) if self._started_s is not None else 0.0,
                "written": dict(self._written),
                "dropped": dict(self._dropped),
                "bytes": dict(self._bytes),
                "flushes": len(self.flush_intervals_s),
                "max_flush_interval_s": max(self.flush_intervals_s, default=None),
                "max_at_risk_s": max(self.at_risk_s, default=None),
                "max_frame_at_risk_s": max(self.frame_at_risk_s, default=None),
                "max_chunk_bytes": max(self.chunk_bytes, default=None),
                "error": self._error,
            }

    def _summary(self) -> dict:
        stats = self.stats()
        summary = {f"written {t}": n for t, n in sorted(stats["written"].items())}
        summary.update({f"dropped {t}": n for t, n in sorted(stats["dropped"].items())})
        summary.update(flushes=stats["flushes"], max_flush_interval_s=stats["max_flush_interval_s"],
                       max_at_risk_s=stats["max_at_risk_s"], max_frame_at_risk_s=stats["max_frame_at_risk_s"],
                       max_chunk_bytes=stats["max_chunk_bytes"], flush_interval_s=self.config.flush_interval_s)
        return summary

    # ------------------------------------------------------------------ writer
    def _run(self) -> None:
        """The message writer: small messages as they come, the flushes and stats at their deadlines."""
        while True:
            with self._sink_lock:
                due_s = min(self._last_flush_s + self.config.flush_interval_s, self._last_periodic_s + STATS_PERIOD_S)
            try:
                kind, item, received_s = self._messages.get(timeout=min(0.1, max(0.0, due_s - self._monotonic())))
            except queue.Empty:
                if self._stop.is_set() and (self._frame_thread is None or not self._frame_thread.is_alive()):
                    return  # (the frame writer's last frames are in, and so are the messages)
            else:
                if self._guarded(self._write_message, kind, item, received_s) is False:
                    return
            if not self._flush_if_due():
                return

    def _run_frames(self) -> None:
        """The frame writer: encodes outside the sink's lock, hands over under it."""
        while True:
            try:
                topic, item, received_s = self._frames.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            if self._guarded(self._write_frame, topic, item, received_s) is False:
                return

    def _guarded(self, write: Callable[..., Any], *args: Any) -> Any:
        """`write(*args)`'s result, or False once the writer has failed (now or before)."""
        if self._error is not None:
            return False
        try:
            return write(*args)
        except Exception as exc:  # a full disk must not take the robot down; say so and stop writing
            self._fail(f"recording {self.path or '(live)'} failed, no more messages are written: {exc}", exc_info=True)
            return False

    def _idle(self) -> bool:
        return self._messages.empty() and self._frames.empty()

    def write_pending(self) -> bool:
        """Write what is queued until both queues are empty, flushing and writing the periodic
        messages whenever they fall due on the way; one thread does it all (`start(thread=False)`: the
        fake clock's tests). False once the writer has failed."""
        while True:
            wrote = self._guarded(self._write_next)
            if self._error is not None or not self._flush_if_due():
                return False
            if not wrote:
                return True

    def _flush_if_due(self) -> bool:
        """Flush, then write the periodic messages, whichever is due; False once the writer has failed."""
        return self._guarded(self._flush_if_due_locked) is not False

    def _flush_if_due_locked(self) -> None:
        with self._sink_lock:
            now_s = self._monotonic()
            if now_s - self._last_flush_s >= self.config.flush_interval_s:
                self._flush(now_s)
            if now_s - self._last_periodic_s >= STATS_PERIOD_S:  # (after the flush: it is due first)
                self._last_periodic_s = now_s
                self._write_periodic()

    def _write_next(self) -> bool:
        """One message: a small one if any waits (they never wait behind frames), else one frame."""
        try:
            kind, item, received_s = self._messages.get_nowait()
        except queue.Empty:
            pass
        else:
            self._write_message(kind, item, received_s)
            return True
        try:
            topic, item, received_s = self._frames.get_nowait()
        except queue.Empty:
            return False
        self._write_frame(topic, item, received_s)
        return True

    def _flush(self, now_s: float) -> None:
        written = self._sink.flush()
        oldest = [t for t in (self._oldest_unflushed_s, self._oldest_unflushed_frame_s) if t is not None]
        if oldest:
            flushed_s = self._clock()
            self.flush_intervals_s.append(now_s - self._last_flush_s)
            if self._oldest_unflushed_s is not None:
                self.at_risk_s.append(flushed_s - self._oldest_unflushed_s)
            if self._oldest_unflushed_frame_s is not None:
                self.frame_at_risk_s.append(flushed_s - self._oldest_unflushed_frame_s)
            if written is not None:
                self.chunk_bytes.append(written)
        self._oldest_unflushed_s = self._oldest_unflushed_frame_s = None
        self._last_flush_s = now_s

    def _fail(self, message: str, exc_info: bool = False) -> None:
        with self._lock:
            self._error = self._error or message
        log.error("%s", message, exc_info=exc_info)
        if self._on_failure is not None:
            try:
                self._on_failure(message)
            except Exception:
                log.exception("reporting the recorder's failure failed")

    def _write_periodic(self) -> None:
        t_s, received_s = self._link_clock(), self._clock()
        self._write_scene(t_s, received_s)  # re-sent so a Foxglove seek finds the twin and goals
        self._write_world_odom(t_s, received_s, force=True)
        stats = self.stats()
        new = slice(self._reported_flushes, len(self.flush_intervals_s))
        new_risk = slice(self._reported_at_risk, len(self.at_risk_s))
        self._reported_flushes, self._reported_at_risk = len(self.flush_intervals_s), len(self.at_risk_s)
        self._json(ch.STATS, {
            "stamp_s": t_s, "written": stats["written"], "dropped": stats["dropped"],
            "queued_messages": self._messages.qsize(), "queued_frames": self._frames.qsize(),
            "flushes": stats["flushes"],
            "flush_intervals_s": self.flush_intervals_s[new], "at_risk_s": self.at_risk_s[new_risk],
            "max_at_risk_s": stats["max_at_risk_s"],
            "max_frame_at_risk_s": stats["max_frame_at_risk_s"],
            "last_flush_interval_s": self.flush_intervals_s[-1] if self.flush_intervals_s else None,
            "max_flush_interval_s": stats["max_flush_interval_s"],
            "last_chunk_bytes": self.chunk_bytes[-1] if self.chunk_bytes else None,
            "max_chunk_bytes": stats["max_chunk_bytes"],
        }, t_s, received_s)

    def _write_world_odom(self, t_s: float, received_s: float, force: bool = False,
                          T_world_odom: vtf.SE3 | None = None) -> None:
        """map → odom (and the camera mount) when the localiser's correction (`T_world_odom`, else
        the one in force now) changed, or `force`."""
        T_world_odom = T_world_odom if T_world_odom is not None else self._T_world_odom()
        with self._sink_lock:
            if not force and T_world_odom is self._written_T_world_odom:
                return
            self._written_T_world_odom = T_world_odom
            self._proto(ch.TF, ch.fixed_transforms(t_s, T_world_odom, self.T_base_camera), t_s, received_s)

    def _write_message(self, kind: str, item: Any, received_s: float) -> None:
        if kind == "odometry":
            odom, T_world_odom = item
            self._write_world_odom(odom.stamp_s, received_s, T_world_odom=T_world_odom)
            self._proto(ch.ODOM, ch.odometry(odom), odom.stamp_s, received_s)
            self._proto(ch.TF, ch.odom_transform(odom), odom.stamp_s, received_s)
            self._proto(ch.ROBOT_POSE, ch.pose_in_world(odom.stamp_s, T_world_odom @ odom.T_odom_base),
                        odom.stamp_s, received_s)
        elif kind == "command":
            t_s, sent = item
            self._json(ch.COMMAND, {
                "stamp_s": t_s, "linear_mps": sent.command.linear_mps, "angular_rps": sent.command.angular_rps,
                "reason": sent.reason, "seq": sent.source.seq if sent.source else None,
            }, t_s, received_s)
        elif kind == "input":
            t_s, drive = item
            self._json(ch.INPUT, {
                "stamp_s": t_s, "linear_mps": drive.linear_mps, "angular_rps": drive.angular_rps,
                "deadman": drive.deadman, "seq": drive.seq, "lease_holder": self._lease_holder,
            }, t_s, received_s)
        elif kind == "event":
            t_s, event = item
            if event.kind == "lease_acquired":
                self._lease_holder = event.data.get("holder")
            elif event.kind == "lease_released":
                self._lease_holder = None
            self._proto(ch.EVENTS, ch.event_log(event, t_s), t_s, received_s)
        elif kind == "goals":
            t_s, self._goals = item
            self._write_scene(t_s, received_s)

    def _write_scene(self, t_s: float, received_s: float) -> None:
        self._proto(ch.SCENE, ch.scene_update(t_s, self._goals, self.goal_radius_m), t_s, received_s)

    def _write_frame(self, topic: str, item: Any, received_s: float) -> None:
        if topic == ch.CLOUD:
            cloud: LiveCloud = item
            self._proto(ch.CLOUD, ch.point_cloud(cloud), cloud.stamp_s, received_s, frame=True)
            return
        frame: RgbdFrame = item
        t_s = frame.stamp_s
        # All three encoded first, then handed over together (calibration and colour first: a reader
        # meeting the depth image has the rest of the frame).
        messages = [(ch.CALIBRATION, ch.calibration(t_s, frame.camera))]
        if frame.color is not None:
            messages.append((ch.COLOR, ch.color_jpeg(t_s, frame.color, frame.color_order, self.config.jpeg_quality)))
        messages.append((ch.DEPTH, ch.depth_png(t_s, frame.depth, frame.depth_scale_m)))
        for topic, message in messages:
            self._proto(topic, message, t_s, received_s, frame=True)

    # The message is already built (images encoded) when these take the sink's lock.
    def _proto(self, topic: str, message: Any, t_s: float, received_s: float, frame: bool = False) -> None:
        with self._sink_lock:
            self._count(topic, self._sink.write_proto(topic, message, ch.stamp_ns(received_s), ch.stamp_ns(t_s)),
                        received_s, frame)

    def _json(self, topic: str, payload: dict, t_s: float, received_s: float) -> None:
        name, schema = ch.JSON_SCHEMAS[topic]
        with self._sink_lock:
            self._count(topic, self._sink.write_json(topic, name, schema, payload, ch.stamp_ns(received_s),
                                                     ch.stamp_ns(t_s)), received_s)

    def _count(self, topic: str, size: int, received_s: float, frame: bool = False) -> None:
        if frame:
            if self._oldest_unflushed_frame_s is None or received_s < self._oldest_unflushed_frame_s:
                self._oldest_unflushed_frame_s = received_s
        elif self._oldest_unflushed_s is None or received_s < self._oldest_unflushed_s:
            self._oldest_unflushed_s = received_s
        with self._lock:
            self._written[topic] += 1
            self._bytes[topic] += size
