"""`SimLink`: the simulated robot behind `RobotLink`, exactly like a real link.

Threads: physics (steps the world at `physics_hz`, publishes odometry, battery and events when
due), camera (renders at `camera.rate_hz`, or as fast as it can when a frame takes longer, each
frame stamped at its capture time and published after the camera latency). With
`manual_step: true` there are no threads; the owner calls `step(dt)` and everything is published
synchronously from that call (deterministic tests of the whole link).

Camera frames go through the configured transport (`rf.sim.transport`: raw, or compressedDepth
png | rvl, encoded as a robot's publisher would and decoded as the rosbridge link does) before
they are published, and the uplink is metered like a real link's.
With `transport: stereo` the camera thread plays the robot's side of the paper's stereo stream —
renders the left/right pair and JPEG-encodes it with its camera_info — and a `StereoWorker` plays
the operator's: it decodes and matches the newest pair and publishes the depth of the left camera
(`rf.links.stereo_stream`, the rosbridge link's stereo path too).
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time

import viser.transforms as vtf

from rf.frames import se2_to_se3
from rf.links.base import LinkDown, LinkState, RgbdFrame, RobotLink, VelocityCommand
from rf.links.stereo_stream import StereoWorker
from rf.links.uplink import UplinkMeter, UplinkStatus
from rf.sim import transport
from rf.sim.bodies import SimBodies
from rf.sim.config import SimLinkConfig
from rf.sim.maze import Goal, MazeConfig
from rf.sim.world import Delivery, SimWorld

log = logging.getLogger(__name__)

TRUTH_HISTORY_S = 5.0  # simulated seconds of ground truth kept for `true_pose_at`
CATCH_UP_STEPS = 20  # physics steps run back to back at most when behind the wall clock


class SimLink(RobotLink):
    """A simulated TurtleBot3 Burger with an RGB-D camera in the study maze."""

    def __init__(self, config: SimLinkConfig, T_base_camera: vtf.SE3, maze: MazeConfig | None = None,
                 bodies: SimBodies | None = None, name: str = "burger", colour: tuple[int, int, int] = (230, 120, 30)) -> None:
        """`bodies`, `name`, `colour`: this robot among several in one maze (`rf.sim.bodies`)."""
        super().__init__()
        self.config = config
        self.world = SimWorld(config, T_base_camera, maze=maze, epoch_s=time.time(), inline_camera=config.manual_step,
                              bodies=bodies, name=name, colour=colour)
        self._lock = threading.Lock()  # guards the world
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._started = False
        self._started_at: tuple[float, float] | None = None  # (monotonic s, sim s) at start
        # Ground truth by simulated time, each physics step of the last TRUTH_HISTORY_S: what the
        # robot's pose was at a stamp (the shown pose is for the stamp of its odometry, not for now).
        self._truth: collections.deque[tuple[float, float, float, float]] = collections.deque(
            maxlen=max(2, int(TRUTH_HISTORY_S * config.physics_hz)))
        self._closed = False
        self._carry = transport.make_carrier(config.transport)
        self.meter = UplinkMeter()
        stereo = config.transport == "stereo" and not config.manual_step
        self.stereo = StereoWorker(config.camera.stereo.matcher, self._publish_frame, "sim-stereo") if stereo else None

    @property
    def T_world_odom(self) -> vtf.SE3:
        """Where the odom frame (the start pose) sits in the world: the config's `robot.start_pose` should match."""
        return self.world.T_world_odom

    # -- RobotLink -------------------------------------------------------------------------------
    def uplink(self) -> UplinkStatus:
        return self.meter.status(transport.label(self.config.transport), None)

    def start(self) -> None:
        if self._started:
            return
        self._started = True
        with self._lock:
            self.world.epoch_s = time.time() - self.world.sim_time_s
            self._started_at = (time.monotonic(), self.world.sim_time_s)
        self._set_status(LinkState.CONNECTED, "simulator")
        if self.config.manual_step:
            return
        self._threads = [threading.Thread(target=self._physics_loop, name="sim-physics", daemon=True)]
        if self.config.camera.enabled:
            self._threads.append(threading.Thread(target=self._camera_loop, name="sim-camera", daemon=True))
            if self.stereo is not None:
                self.stereo.start()
        for thread in self._threads:
            thread.start()

    def send_velocity(self, command: VelocityCommand) -> None:
        if not self.connected:
            raise LinkDown(f"simulator is {self.status.state.value}")
        with self._lock:
            self.world.command(command.linear_mps, command.angular_rps)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._lock:
            self.world.command(0.0, 0.0)
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self.stereo is not None:
            self.stereo.close()
        self._set_status(LinkState.CLOSED, "simulator stopped")

    # -- simulator extras ----------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance the simulation by `dt_s` and publish what became due (manual stepping only)."""
        if not self.config.manual_step:
            raise RuntimeError("SimLink.step is for manual_step: true; this link runs its own threads")
        with self._lock:
            due = self.world.step(dt_s)
            self._truth.append((self.world.now_s, *self.world.true_pose_2d()))
        self._publish(due)

    def select_route(self, name: str) -> None:
        """Make `name` the active route; its goals are timed from now."""
        with self._lock:
            self.world.select_route(name)

    def now_s(self) -> float:
        """The simulator's clock: `epoch_s` + simulated seconds (what its stamps read)."""
        with self._lock:
            return self.world.now_s

    def route_start(self, name: str) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) in the world of route `name`'s start."""
        if name not in self.world.maze.routes:
            self.world.select_route(name)  # raises, naming the known routes
        start = self.world.maze.routes[name].start
        return start.x_m, start.y_m, start.yaw_rad

    def place_at_route_start(self, name: str) -> float:
        """Put the robot down at rest at the start of route `name` and make it the active route;
        returns the simulator's time of the move (odometry stamped later shows it there)."""
        x_m, y_m, yaw_rad = self.route_start(name)
        with self._lock:
            self.world.place_at(x_m, y_m, yaw_rad)
            self.world.select_route(name)
            self._truth.clear()  # no pose between the old place and the new one
            self._truth.append((self.world.now_s, x_m, y_m, yaw_rad))
            return self.world.now_s

    def goals(self) -> tuple[str, list[Goal], int]:
        """(route, its goals, index of the next one)."""
        with self._lock:
            return self.world.route, list(self.world.goals), self.world.goal_index

    def true_pose(self) -> vtf.SE3:
        """Ground-truth `T_world_base` (tests, debugging)."""
        with self._lock:
            return self.world.true_pose()

    def true_pose_at(self, stamp_s: float) -> vtf.SE3 | None:
        """Ground-truth `T_world_base` at `stamp_s` (the link's clock), interpolated between physics
        steps; None outside the last `TRUTH_HISTORY_S`."""
        with self._lock:
            history = list(self._truth)
            if history and history[-1][0] < stamp_s <= self.world.now_s + 1e-9:  # (placed since the last step)
                history.append((self.world.now_s, *self.world.true_pose_2d()))
        if not history or not history[0][0] - 1e-9 <= stamp_s <= history[-1][0] + 1e-9:
            return None
        for (t0, x0, y0, a0), (t1, x1, y1, a1) in zip(reversed(history[:-1]), reversed(history)):
            if t0 <= stamp_s:  # the newest pair around it (queried stamps are recent)
                f = 0.0 if t1 <= t0 else min(1.0, (stamp_s - t0) / (t1 - t0))
                yaw = a0 + f * math.remainder(a1 - a0, math.tau)
                return se2_to_se3(x0 + f * (x1 - x0), y0 + f * (y1 - y0), yaw)
        t, x, y, a = history[-1]
        return se2_to_se3(x, y, a)

    # -- threads -------------------------------------------------------------------------------------
    def _publish(self, due: list[Delivery]) -> None:
        for item in due:
            if item.topic == "rgbd":
                self._publish_frame(item.message)
            else:
                getattr(self, item.topic).publish(item.message)

    def _publish_frame(self, frame: RgbdFrame) -> None:
        """Through the transport, metered, to the listeners."""
        carried = self._carry(frame)
        self.meter.received(carried.wire_bytes)
        self.meter.frame(self.world.now_s - frame.stamp_s)  # in the link's clock, as its stamps (a float read: no lock)
        self.meter.decoded(carried.decode_s)
        self.rgbd.publish(carried.frame)

    def _physics_loop(self) -> None:
        """Steps at `physics_hz` × `speed_factor` on the wall clock. Behind it (a busy machine), up
        to `CATCH_UP_STEPS` steps run back to back, so simulated time keeps up with the wall clock
        instead of falling ever further behind; what cannot be caught up is `lag_s()`."""
        dt = 1.0 / self.config.physics_hz
        period = dt / self.config.speed_factor
        next_tick = time.monotonic()
        while not self._stop.is_set():
            for _ in range(CATCH_UP_STEPS):
                with self._lock:
                    due = self.world.step(dt)
                    self._truth.append((self.world.now_s, *self.world.true_pose_2d()))
                self._publish(due)
                next_tick += period
                if next_tick > time.monotonic():
                    break
            delay = next_tick - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def drop_backlog(self) -> float:
        """Stop catching up: the simulation goes on at `speed_factor` from where it is, its clock
        (stamps) unchanged, and `lag_s` counts from here. A study trial starts so: catching up a
        backlog (a busy start-up leaves tens of seconds) runs the robot many times faster than the
        participant's hand, and the camera and localiser, paced by the wall clock, fall behind
        it. Returns the backlog dropped, in wall seconds."""
        dropped_s = self.lag_s()
        with self._lock:
            if self._started_at is not None:
                self._started_at = (time.monotonic(), self.world.sim_time_s)
        return dropped_s

    def lag_s(self) -> float:
        """How far the simulation is behind the wall clock, in wall seconds (0: keeping up)."""
        with self._lock:
            if self._started_at is None or self.config.manual_step:
                return 0.0
            wall_s, sim_s = self._started_at
            expected_sim_s = sim_s + (time.monotonic() - wall_s) * self.config.speed_factor
            return max(0.0, (expected_sim_s - self.world.sim_time_s) / self.config.speed_factor)

    def _camera_loop(self) -> None:
        period = 1.0 / (self.config.camera.rate_hz * self.config.speed_factor)
        latency = self.config.camera.latency_s / self.config.speed_factor
        next_tick = time.monotonic()
        while not self._stop.is_set():
            with self._lock:  # only the pose is read under the lock; rendering runs outside it
                pose_2d = self.world.true_pose_2d()
                stamp = self.world.now_s
            captured = time.monotonic()
            if self.stereo is not None:
                frame = self.world.capture_stereo_at(pose_2d, stamp)
            else:
                frame = self.world.capture_frame_at(pose_2d, stamp)
            wait = captured + latency - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                break
            if self.stereo is not None:
                self.stereo.submit(frame)  # matched on the worker, published from there
            else:
                self._publish_frame(frame)
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:  # slower than the rate: run at the rate rendering allows
                next_tick = time.monotonic()
