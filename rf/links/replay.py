"""`ReplayLink`: a recorded session (MCAP from `rf.record`) played back behind `RobotLink`.

Odometry goes to the pose buffer and depth/colour frames to fusion exactly as from a live robot,
so the console, the XR page and the headless renderer show the session as it happened. A thread
of the link's own paces the messages by their recorded time / `rate`; pause, seek and rate changes
restart the read at the current position. Stamps are mapped onto the wall clock
(`t_wall = t0_wall + (t_rec − t0_rec) / rate`, re-anchored at every start, seek and rate change),
so they keep increasing through a backward seek and a loop, as the pose buffer expects.

Driving is refused (`drive_refusal`): the arbiter answers every drive input with that message, and
`send_velocity` takes only the arbiter's zeros.
"""

from __future__ import annotations

import logging
import pathlib
import threading
import time
from typing import Literal

import pydantic
import viser.transforms as vtf

from rf.links.base import LinkDown, LinkEvent, LinkState, Odometry, RgbdFrame, RobotLink, VelocityCommand
from rf.record import channels as ch
from rf.record.reader import Recording

log = logging.getLogger(__name__)

_TOPICS = (ch.ODOM, ch.CALIBRATION, ch.COLOR, ch.DEPTH, ch.EVENTS)
SKIP_LATE_S = 0.1  # a camera frame reached this late is not decoded


class ReplayLinkConfig(pydantic.BaseModel):
    """`link: {type: replay, file: x.mcap, rate: 1.0, loop: false}`."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)

    type: Literal["replay"] = "replay"
    file: pathlib.Path = pydantic.Field(description="an MCAP recording; relative paths resolve against the config's folder")
    rate: float = pydantic.Field(1.0, gt=0.0, le=50.0, description="recorded seconds played per wall second")
    loop: bool = False


class ReplayLink(RobotLink):
    def __init__(self, config: ReplayLinkConfig, path: pathlib.Path | None = None) -> None:
        super().__init__()
        self.config = config
        self.recording = Recording(path or config.file)
        self._start_ns, self._end_ns = self._span()
        self.T_world_odom = self._recorded_T_world_odom()
        self._cond = threading.Condition()
        self._rate = config.rate
        self._paused = False
        self._position_ns = self._start_ns
        self._generation = 0  # bumped by every control change: the player restarts its read
        self._finished = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.skipped_frames = 0  # depth frames skipped undecoded, too late to show

    def _span(self) -> tuple[int, int]:
        times, odometry = [], 0
        for topic, t_ns, _ in self.recording.messages(topics=_TOPICS):
            times.append(t_ns)
            odometry += topic == ch.ODOM
        if not odometry:
            raise LinkDown(f"{self.recording.path} holds no odometry ({ch.ODOM}): nothing to replay")
        return min(times), max(times)

    def _recorded_T_world_odom(self) -> vtf.SE3:
        for _, _, tfs in self.recording.messages(topics=[ch.TF]):
            T_world_odom = ch.world_odom_of(tfs)
            if T_world_odom is not None:
                return T_world_odom
        return vtf.SE3.identity()

    # -- RobotLink -------------------------------------------------------------------------------
    @property
    def drive_refusal(self) -> str | None:
        return f"replaying the recording {self.recording.path.name}: driving is off"

    def start(self) -> None:
        if self._thread is not None:
            return
        self._set_status(LinkState.CONNECTED, f"replay of {self.recording.path.name}")
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self._thread.start()

    def send_velocity(self, command: VelocityCommand) -> None:
        if not command.is_zero or not self.connected:
            raise LinkDown(self.drive_refusal or "")

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._set_status(LinkState.CLOSED, f"replay of {self.recording.path.name} stopped")

    # -- controls ----------------------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        return (self._end_ns - self._start_ns) * 1e-9

    def state(self) -> dict:
        with self._cond:
            return {
                "file": str(self.recording.path),
                "position_s": min(max(self._position_ns - self._start_ns, 0) * 1e-9, self.duration_s),
                "duration_s": self.duration_s, "rate": self._rate, "paused": self._paused,
                "skipped_frames": self.skipped_frames,
                "finished": self._finished, "loop": self.config.loop,
            }

    def _control(self, **changes) -> None:
        with self._cond:
            for name, value in changes.items():
                setattr(self, name, value)
            self._generation += 1
            self._cond.notify_all()

    def pause(self, paused: bool = True) -> None:
        self._control(_paused=paused)

    def set_rate(self, rate: float) -> None:
        if not 0.0 < rate <= 50.0:
            raise ValueError(f"rate must be in (0, 50], not {rate!r}")
        self._control(_rate=float(rate))

    def seek(self, position_s: float) -> None:
        """Jump to `position_s` seconds after the recording's start (clamped to its span)."""
        if not 0.0 <= position_s <= self.duration_s:
            raise ValueError(f"position_s must be in [0, {self.duration_s:.3f}], not {position_s!r}")
        self._control(_position_ns=self._start_ns + int(position_s * 1e9), _finished=False)

    # -- player thread ------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                while (self._paused or self._finished) and not self._stop.is_set():
                    self._cond.wait()
                generation, rate, from_ns = self._generation, self._rate, self._position_ns
            if self._stop.is_set():
                return
            if self._play(generation, rate, from_ns):  # reached the end undisturbed
                with self._cond:
                    if self.config.loop:
                        self._position_ns = self._start_ns
                    else:
                        self._finished = True
                if not self.config.loop:
                    self.events.publish(LinkEvent(time.time(), "replay_finished", "replay reached the end"))

    def _play(self, generation: int, rate: float, from_ns: int) -> bool:
        """Publish from `from_ns` on; False as soon as a control change or close interrupts.

        Messages come at their recorded receipt times (log time) / `rate`; their capture stamps
        (the link's clock, which may run apart from the wall clock) are mapped by the same rate
        from the first stamp played. A camera frame reached later than `SKIP_LATE_S` is skipped
        undecoded (counted in `skipped_frames`): above 1× a replay shows fewer frames, not a
        slower session.
        """
        wall0_s = time.time()
        stamp0_s: list[float] = []

        def wall(t_s: float) -> float:
            return wall0_s + (t_s - from_ns * 1e-9) / rate

        def stamp(t_s: float) -> float:
            if not stamp0_s:
                stamp0_s.append(t_s)
            return wall0_s + (t_s - stamp0_s[0]) / rate

        camera = None
        color: tuple[int, object] | None = None
        for topic, t_ns, msg in self.recording.messages(topics=_TOPICS, start_ns=from_ns):
            with self._cond:
                late_s = 0.0
                while self._generation == generation and not self._stop.is_set():
                    delay_s = wall(t_ns * 1e-9) - time.time()
                    if delay_s <= 0:
                        late_s = -delay_s
                        break
                    self._cond.wait(delay_s)
                if self._generation != generation or self._stop.is_set():
                    return False
                self._position_ns = t_ns
            if topic in (ch.COLOR, ch.DEPTH) and late_s > SKIP_LATE_S:
                self.skipped_frames += topic == ch.DEPTH
                continue
            if topic == ch.ODOM:
                odom = ch.odometry_of(msg)
                self.odometry.publish(Odometry(stamp(odom.stamp_s), odom.T_odom_base, odom.linear_mps, odom.angular_rps))
            elif topic == ch.CALIBRATION:
                camera = ch.camera_of(msg)
            elif topic == ch.COLOR:
                color = (msg.timestamp.ToNanoseconds(), ch.color_of(msg))
            elif topic == ch.DEPTH and camera is not None:
                frame_ns = msg.timestamp.ToNanoseconds()
                self.rgbd.publish(RgbdFrame(
                    stamp_s=stamp(frame_ns * 1e-9), depth=ch.depth_of(msg), depth_scale_m=0.001, camera=camera,
                    color=color[1] if color is not None and color[0] == frame_ns else None,
                ))
            elif topic == ch.EVENTS:
                self.events.publish(LinkEvent(stamp(msg.timestamp.ToNanoseconds() * 1e-9), msg.name, msg.message))
        return True
