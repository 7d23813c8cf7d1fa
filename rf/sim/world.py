"""`SimWorld`: the whole simulation on a simulated clock, advanced only by `step(dt)`.

Deterministic for a given config and seed: tests drive it directly; `SimLink` drives it from a
thread against the wall clock. Stamps are `epoch_s + simulated seconds` (the link sets `epoch_s`
to `time.time()` at start, so with speed factor 1 they are wall-clock stamps).

Odometry integrates the *measured* motion of every physics step (true arc, distorted by scale
errors, random-walk noise and gyro drift) from the identity at the start pose, so with every error
zero it equals `T_world_odom⁻¹ · T_world_base` exactly (to rounding). Messages carry their capture
stamp and are handed out by `step` once `stamp + latency` has passed.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
from typing import Any

import cv2
import numpy as np
import pydantic
import viser.transforms as vtf

from rf.frames import yaw_of, se2_to_se3
from rf.fusion.stereo import StereoCamera, StereoMatcher
from rf.links.base import BatteryState, LinkEvent, Odometry, RgbdFrame
from rf.links.diff_drive_odometry import wrap_angle
from rf.links.stereo_stream import StereoPair, stereo_frame
from rf.sim.bodies import Body, SimBodies, draw_bodies
from rf.sim.camera import RenderedView, SimCamera
from rf.sim.config import SimLinkConfig
from rf.sim.geometry import MazeGeometry, build_geometry
from rf.sim.maze import Box, Goal, MazeConfig, Pose2D, SimConfigError, describe_validation_error, load_maze
from rf.sim.robot import DiffDriveRobot, Segment, advance
from rf.sim.texture import SurfaceTexture

Message = Odometry | RgbdFrame | BatteryState | LinkEvent


@dataclasses.dataclass(frozen=True)
class Delivery:
    """A message that became due: `topic` is the RobotLink topic name it belongs on."""

    topic: str  # "odometry" | "rgbd" | "battery" | "events"
    message: Message


class SimWorld:
    """Robot, sensors, goals and clock of one simulation run."""

    def __init__(
        self,
        config: SimLinkConfig,
        T_base_camera: vtf.SE3,
        maze: MazeConfig | None = None,
        epoch_s: float = 0.0,
        inline_camera: bool = True,
        bodies: SimBodies | None = None,
        name: str = "burger",
        colour: tuple[int, int, int] = (230, 120, 30),
    ) -> None:
        """`bodies`: the other robots in this maze (a fleet), kept clear of and seen; `name` and
        `colour`: this robot's there."""
        self.config = config
        self.bodies, self.name, self.colour = bodies, name, colour
        self.scene_maze = maze if maze is not None else load_maze(config.maze_path())  # what the splats show
        if config.route not in self.scene_maze.routes:
            raise SimConfigError(f"route {config.route!r} is not in the maze (routes: {sorted(self.scene_maze.routes)})")
        self.T_base_camera = T_base_camera
        self._moves = sorted((b.move_at_s, b.name) for b in config.extra_boxes if b.move_at_s is not None)
        self._build_world({b.name: b.min_xy for b in config.extra_boxes})
        start = config.start_pose or self.maze.routes[config.route].start
        try:
            self.robot = self._new_robot(start.x_m, start.y_m, start.yaw_rad)
        except ValueError as exc:
            raise SimConfigError(str(exc)) from exc
        self._publish_body()
        self.start_pose: Pose2D = start
        self.T_world_odom = se2_to_se3(start.x_m, start.y_m, start.yaw_rad)
        self.epoch_s = float(epoch_s)
        self.inline_camera = inline_camera
        self.sim_time_s = 0.0
        seeds = np.random.SeedSequence(config.seed).spawn(2)
        self._odom_rng = np.random.default_rng(seeds[0])
        self._camera_rng = np.random.default_rng(seeds[1])
        self._odom = (0.0, 0.0, 0.0)  # x, y, yaw of base in odom, as measured
        self._distance_m = 0.0
        self._pending: list[tuple[float, int, Delivery]] = []
        self._seq = itertools.count()
        self._next_odom_s = 0.0
        self._next_camera_s = 0.0
        self._next_battery_s = 0.0
        self._stereo_matcher = StereoMatcher(config.camera.stereo.matcher)  # the inline camera's (manual stepping)
        self.select_route(config.route)

    def _build_world(self, extra_min_xy: dict[str, tuple[float, float]]) -> None:
        """The maze plus the extra boxes at `extra_min_xy`, and everything derived from it."""
        extras = []
        for b in self.config.extra_boxes:
            x0, y0 = extra_min_xy[b.name]
            size = (b.max_xy[0] - b.min_xy[0], b.max_xy[1] - b.min_xy[1])
            extras.append(Box(name=b.name, kind="obstacle", min_xy=(x0, y0), max_xy=(x0 + size[0], y0 + size[1]),
                              height_m=b.height_m, color=b.color))
        try:
            self.maze = MazeConfig.model_validate({**self.scene_maze.model_dump(), "boxes": [*self.scene_maze.boxes, *extras]})
        except pydantic.ValidationError as exc:
            raise SimConfigError(f"link.extra_boxes: {describe_validation_error(exc)}") from exc
        camera = self.config.camera
        if self.config.transport == "stereo" and self.maze.texture.grain_amp == 0 and camera.stereo.grain_amp > 0:
            grained = self.maze.texture.model_copy(update={"grain_amp": camera.stereo.grain_amp})
            self.maze = self.maze.model_copy(update={"texture": grained})
        self.extra_min_xy = dict(extra_min_xy)
        self.geometry: MazeGeometry = build_geometry(self.maze)
        self.texture = SurfaceTexture(self.geometry)
        self.camera = SimCamera(
            self.geometry, self.texture, self.config.camera.intrinsics(), self.config.camera.min_depth_m,
            self.config.camera.max_depth_m,
        )
        ss = camera.stereo.supersample if self.config.transport == "stereo" else 1
        self._stereo_render = self.camera if ss == 1 else SimCamera(
            self.geometry, self.texture, self.config.camera.intrinsics().scaled(camera.width * ss, camera.height),
            camera.min_depth_m, camera.max_depth_m,
        )  # fmt: skip
        if hasattr(self, "robot"):
            self.robot.geometry = self.geometry

    def on_extra_box(self, points_world: np.ndarray, tolerance_m: float = 0.01) -> np.ndarray:
        """(N, 3) world points → (N,) bool: the point lies on an extra box (the truth for change highlighting)."""
        d, surface = self.geometry.nearest_surface(points_world)
        box = self.geometry.box_index[surface]
        return (d <= tolerance_m) & (box >= len(self.scene_maze.boxes)) & (box < len(self.maze.boxes))

    def _move_boxes(self) -> None:
        moved = dict(self.extra_min_xy)
        while self._moves and self._moves[0][0] <= self.sim_time_s + 1e-9:
            _, name = self._moves.pop(0)
            moved[name] = next(b.move_to_min_xy for b in self.config.extra_boxes if b.name == name)
        if moved != self.extra_min_xy:
            self._build_world(moved)

    # -- clock and state -------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        """Current stamp (`time.time()` scale)."""
        return self.epoch_s + self.sim_time_s

    def true_pose(self) -> vtf.SE3:
        """Ground truth `T_world_base`."""
        return se2_to_se3(self.robot.x_m, self.robot.y_m, self.robot.yaw_rad)

    def true_pose_2d(self) -> tuple[float, float, float]:
        return self.robot.x_m, self.robot.y_m, self.robot.yaw_rad

    def odometry_pose(self) -> vtf.SE3:
        """`T_odom_base` as the odometry measures it now."""
        return se2_to_se3(*self._odom)

    def command(self, linear_mps: float, angular_rps: float) -> tuple[float, float]:
        """Target twist, clamped to the board limits; returns the clamped values."""
        return self.robot.command(linear_mps, angular_rps)

    def state(self) -> dict[str, Any]:
        """A snapshot for printing and the UI (plain floats)."""
        x, y, yaw = self.true_pose_2d()
        return {
            "t_s": round(self.sim_time_s, 4),
            "x_m": x,
            "y_m": y,
            "yaw_rad": yaw,
            "linear_mps": self.robot.linear_mps,
            "angular_rps": self.robot.angular_rps,
            "in_contact": self.robot.in_contact,
            "route": self.route,
            "next_goal": self.goals[self.goal_index].name if self.goal_index < len(self.goals) else None,
        }

    # -- goals -------------------------------------------------------------------------------------
    def select_route(self, name: str) -> None:
        """Make `name` the active route: its goals are to be reached in order, timed from now."""
        if name not in self.maze.routes:
            raise SimConfigError(f"route {name!r} is not in the maze (routes: {sorted(self.maze.routes)})")
        self.route = name
        self.goals: list[Goal] = list(self.maze.routes[name].goals)
        self.goal_index = 0
        self._route_started_s = self.sim_time_s
        self._last_goal_s = self.sim_time_s

    def place_at(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Put the robot down at rest at a world pose (the experimenter carrying it to a route's start).

        The odometry takes the move as driven without error, so `T_world_odom` stays valid.
        """
        try:
            self.robot = self._new_robot(x_m, y_m, yaw_rad)
        except ValueError as exc:
            raise SimConfigError(str(exc)) from exc
        self._publish_body()
        T_odom_base = self.T_world_odom.inverse() @ se2_to_se3(x_m, y_m, yaw_rad)
        x, y = T_odom_base.translation()[:2]
        self._odom = (float(x), float(y), yaw_of(T_odom_base))

    def _new_robot(self, x_m: float, y_m: float, yaw_rad: float) -> DiffDriveRobot:
        others = None
        if self.bodies is not None:
            bodies, name = self.bodies, self.name
            others = lambda x, y, r: bodies.clearance_m(name, x, y, r)  # noqa: E731
        return DiffDriveRobot(self.geometry, self.config.robot, x_m, y_m, yaw_rad, others)

    def _publish_body(self) -> None:
        if self.bodies is not None:
            self.bodies.update(self.name, Body(self.name, self.robot.x_m, self.robot.y_m, self.config.robot.radius_m, self.colour))

    def _check_goal(self) -> LinkEvent | None:
        if self.goal_index >= len(self.goals):
            return None
        goal, tol = self.goals[self.goal_index], self.maze.goal_tolerance
        if math.hypot(self.robot.x_m - goal.x_m, self.robot.y_m - goal.y_m) > tol.position_m:
            return None
        if tol.yaw_rad is not None and abs(wrap_angle(self.robot.yaw_rad - goal.yaw_rad)) > tol.yaw_rad:
            return None
        elapsed = self.sim_time_s - self._route_started_s
        data = {
            "route": self.route,
            "goal": goal.name,
            "index": self.goal_index,
            "elapsed_s": elapsed,
            "split_s": self.sim_time_s - self._last_goal_s,
            "last": self.goal_index == len(self.goals) - 1,
        }
        self._last_goal_s = self.sim_time_s
        self.goal_index += 1
        # "sim_goal_reached": the simulator's own check on its ground truth; the served goal tracker
        # emits the one goal_reached per goal of a trial.
        return LinkEvent(self.now_s, "sim_goal_reached", f"route {self.route}: reached {goal.name} after {elapsed:.1f} s", data)

    # -- sensors -----------------------------------------------------------------------------------
    def _measure(self, seg: Segment, dt_s: float) -> Segment:
        m = self.config.odometry
        ds = seg.ds_m * (1 + m.linear_scale_error)
        dyaw = seg.dyaw_rad * (1 + m.angular_scale_error) + m.yaw_drift_rps * dt_s
        if m.linear_noise_m_per_sqrt_m > 0 and seg.ds_m != 0:
            ds += m.linear_noise_m_per_sqrt_m * math.sqrt(abs(seg.ds_m)) * self._odom_rng.standard_normal()
        if m.angular_noise_rad_per_sqrt_rad > 0 and seg.dyaw_rad != 0:
            dyaw += m.angular_noise_rad_per_sqrt_rad * math.sqrt(abs(seg.dyaw_rad)) * self._odom_rng.standard_normal()
        return Segment(ds, dyaw)

    def capture_frame(self) -> RgbdFrame:
        """Render the camera at the current true pose, stamped now (its capture time)."""
        return self.capture_frame_at(self.true_pose_2d(), self.now_s)

    def capture_frame_at(self, pose_2d: tuple[float, float, float], stamp_s: float) -> RgbdFrame:
        """Render the camera with the base at world pose (x, y, yaw), stamped `stamp_s`.

        Reads only immutable state and the camera's noise generator, so the link's camera thread
        calls it without holding the world's lock. With `transport: stereo` the frame is the stereo
        pair's, matched here (the threaded link matches on a worker instead: `capture_stereo_at`).
        """
        c = self.config.camera
        if self.config.transport == "stereo":
            return stereo_frame(self.capture_stereo_at(pose_2d, stamp_s), self._stereo_matcher)
        T_world_camera = se2_to_se3(*pose_2d) @ self.T_base_camera
        view = self.camera.render(T_world_camera)
        depth, rgb = view.depth_m, view.color
        if self.bodies is not None:  # the fleet's other robots, in front of the maze where nearer
            depth, rgb = draw_bodies(depth, rgb, self.camera.camera, T_world_camera, self.bodies.others(self.name),
                                     c.max_depth_m)
        if c.depth_noise_m_at_1m > 0:
            noise = self._camera_rng.standard_normal(depth.shape, dtype=np.float32)
            depth = np.where(depth > 0, depth + np.float32(c.depth_noise_m_at_1m) * depth * depth * noise, 0)
            depth = depth.astype(np.float32)
        if c.dropout_fraction > 0:
            depth = np.where(self._camera_rng.random(depth.shape, dtype=np.float32) < c.dropout_fraction, 0, depth)
            depth = depth.astype(np.float32)
        return RgbdFrame(
            stamp_s=stamp_s, depth=depth, depth_scale_m=1.0, camera=self.camera.camera, color=rgb, color_order="rgb"
        )

    @property
    def stereo_camera(self) -> StereoCamera:
        """The rectified pair: the configured camera on the left, the right one `baseline_m` along its +x."""
        cam = self.camera.camera
        return StereoCamera(cam, self.config.camera.stereo.baseline_m, cam.cx)

    def stereo_camera_infos(self, ros_version: int = 2) -> tuple[dict, dict]:
        """(left, right) `sensor_msgs/CameraInfo` bodies the robot publishes with its pair
        (the right's P[0, 3] = −fx · baseline); `StereoCamera.from_camera_infos` reads them back."""
        return self.stereo_camera.camera_infos(ros_version)

    def _stereo_poses(self, pose_2d: tuple[float, float, float]) -> tuple[vtf.SE3, vtf.SE3]:
        """(T_world_left, T_world_right) with the base at world pose (x, y, yaw)."""
        T_world_left = se2_to_se3(*pose_2d) @ self.T_base_camera
        T_left_right = vtf.SE3.from_translation(np.array([self.config.camera.stereo.baseline_m, 0.0, 0.0]))
        return T_world_left, T_world_left @ T_left_right

    def render_stereo(self, pose_2d: tuple[float, float, float]) -> tuple[RenderedView, RenderedView]:
        """(left, right) exact views (one ray a pixel) with the base at world pose (x, y, yaw): the left is the camera's."""
        T_world_left, T_world_right = self._stereo_poses(pose_2d)
        return self.camera.render(T_world_left), self.camera.render(T_world_right)

    def stereo_images(self, pose_2d: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) (H, W, 3) uint8 BGR images the stereo camera takes: each pixel the mean of
        `camera.stereo.supersample` rays across its width, not one ray through its centre."""
        size = (self.camera.camera.width, self.camera.camera.height)
        images = []
        for T in self._stereo_poses(pose_2d):
            bgr = np.ascontiguousarray(self._stereo_render.render(T).color[:, :, ::-1])
            images.append(bgr if self._stereo_render is self.camera else cv2.resize(bgr, size, interpolation=cv2.INTER_AREA))
        return images[0], images[1]

    def capture_stereo_at(self, pose_2d: tuple[float, float, float], stamp_s: float) -> StereoPair:
        """What the robot's stereo camera sends: both images as JPEG, with the pair's camera_info."""
        quality = [cv2.IMWRITE_JPEG_QUALITY, self.config.camera.stereo.jpeg_quality]
        encoded = []
        for image in self.stereo_images(pose_2d):
            ok, jpeg = cv2.imencode(".jpg", image, quality)
            if not ok:
                raise RuntimeError("JPEG encoding of a stereo image failed")
            encoded.append(jpeg.tobytes())
        camera = StereoCamera.from_camera_infos(*self.stereo_camera_infos())
        return StereoPair(stamp_s, encoded[0], encoded[1], camera)

    def _battery(self) -> BatteryState:
        b = self.config.battery
        v = b.full_v - b.drain_v_per_h * self.sim_time_s / 3600 - b.drain_v_per_km * self._distance_m / 1000
        v = max(v, b.empty_v)
        return BatteryState(self.now_s, v, (v - b.empty_v) / (b.full_v - b.empty_v))

    def _post(self, topic: str, message: Message, latency_s: float = 0.0) -> None:
        heapq.heappush(self._pending, (self.sim_time_s + latency_s, next(self._seq), Delivery(topic, message)))

    # -- stepping ----------------------------------------------------------------------------------
    def step(self, dt_s: float) -> list[Delivery]:
        """Advance by `dt_s` simulated seconds (sub-stepped at the physics rate); returns due messages."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be a finite non-negative number, got {dt_s!r}")
        physics_dt = 1.0 / self.config.physics_hz
        n = max(1, math.ceil(dt_s / physics_dt - 1e-9)) if dt_s > 0 else 0
        for _ in range(n):
            self._physics_step(dt_s / n)
        out = []
        while self._pending and self._pending[0][0] <= self.sim_time_s + 1e-12:
            out.append(heapq.heappop(self._pending)[2])
        return out

    def _physics_step(self, dt_s: float) -> None:
        x0, y0 = self.robot.x_m, self.robot.y_m
        result = self.robot.step(dt_s)
        self._publish_body()
        self.sim_time_s += dt_s
        if self._moves and self._moves[0][0] <= self.sim_time_s + 1e-9:
            self._move_boxes()
        self._distance_m += math.hypot(self.robot.x_m - x0, self.robot.y_m - y0)
        for seg in result.segments:
            self._odom = advance(*self._odom, self._measure(seg, dt_s if seg is result.segments[0] else 0.0))
        if result.contact_began:
            nearest = self._nearest_box()
            self._post(
                "events",
                LinkEvent(
                    self.now_s,
                    "collision",
                    f"bumped into {nearest}",
                    {"box": nearest, "x_m": self.robot.x_m, "y_m": self.robot.y_m},
                ),
            )
        goal = self._check_goal()
        if goal is not None:
            self._post("events", goal)
        eps = 1e-9
        if self.sim_time_s + eps >= self._next_odom_s:
            self._next_odom_s += 1.0 / self.config.odometry.rate_hz
            odom = Odometry(self.now_s, self.odometry_pose(), self.robot.linear_mps, self.robot.angular_rps)
            self._post("odometry", odom, self.config.odometry.latency_s)
        if self.inline_camera and self.config.camera.enabled and self.sim_time_s + eps >= self._next_camera_s:
            self._next_camera_s += 1.0 / self.config.camera.rate_hz
            self._post("rgbd", self.capture_frame(), self.config.camera.latency_s)
        if self.sim_time_s + eps >= self._next_battery_s:
            self._next_battery_s += 1.0 / self.config.battery.rate_hz
            self._post("battery", self._battery())

    def _nearest_box(self) -> str:
        """What the robot bumped into: the nearest box, or another robot ("robot NAME") if nearer."""
        g, x, y = self.geometry, self.robot.x_m, self.robot.y_m
        dx = np.maximum(np.maximum(g.box_min_xy[:, 0] - x, x - g.box_max_xy[:, 0]), 0.0)
        dy = np.maximum(np.maximum(g.box_min_xy[:, 1] - y, y - g.box_max_xy[:, 1]), 0.0)
        gaps = np.hypot(dx, dy)
        robot = self.bodies.nearest(self.name, x, y) if self.bodies is not None else None
        if robot is not None and robot[1] < float(gaps.min()):
            return f"robot {robot[0]}"
        return self.maze.all_boxes()[int(np.argmin(gaps))].name
