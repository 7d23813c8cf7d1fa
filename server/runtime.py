"""Everything one served robot needs, wired together: link → pose buffer, fusion, arbiter, viewer.

With several robots (`server.fleet`) each has its own Runtime; the default robot's holds the
scene, the viser view and the renderer, and the others (`host=` it) share them.

```
link.odometry ─► PoseBuffer ─► twin / follow camera / state / goals
link.rgbd, link.points ─► FusionPipeline ─► ChangeMarker ─► clouds ─► Viewer (latest wins), frame telemetry
                                   └─► Localiser (latest wins) ─► T_world_odom(t): pipeline, twin, goals, state
inputs ─► TeleopArbiter ─(fixed rate)─► link.send_velocity
```
"""

from __future__ import annotations

import collections
import logging
import threading
import time

import numpy as np
import viser.transforms as vtf

from rf.config import DEFAULT_ROBOT_NAME, PALETTE, AppConfig
from rf.frames import yaw_of
from rf.fusion import FusionPipeline, LiveCloud, PoseBuffer, PoseUnavailable
from rf.links.base import BatteryState, LinkEvent, Odometry, RobotLink, Topic
from rf.localise import ChangeMarker, Localiser, build_target
from rf.robot import TeleopArbiter
from server.goals import GoalTracker, goal_markers
from server.recording import FoxgloveLive, RecordingControl
from rf.render.renderer import Renderer
from rf.render.view import RENDER_LAYERS, FleetTwin, RenderInputs
from rf.scene.gaussians import GaussianScene
from rf.scene.viser_arrays import to_viser
from server.scene_source import load_world_scene, make_link, routes_for
from server.viewer.view import Viewer

log = logging.getLogger(__name__)


class FrameMeter:
    """Rate, age and size of the live clouds (thread-safe; fed from the fusion worker)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._arrivals: collections.deque[float] = collections.deque(maxlen=30)
        self.last: LiveCloud | None = None

    def add(self, cloud: LiveCloud) -> None:
        with self._lock:
            self._arrivals.append(time.monotonic())
            self.last = cloud

    def rate_hz(self) -> float | None:
        with self._lock:
            if len(self._arrivals) < 2 or time.monotonic() - self._arrivals[-1] > 2.0:
                return None
            return (len(self._arrivals) - 1) / (self._arrivals[-1] - self._arrivals[0])


class Runtime:
    def __init__(self, config: AppConfig, link: RobotLink | None = None, with_viewer: bool = True,
                 name: str = DEFAULT_ROBOT_NAME, colour: tuple[int, int, int] = PALETTE[0],
                 host: "Runtime | None" = None, tinted: bool = False) -> None:
        """`host`: the default robot's runtime, whose scene and viewer this robot shares (a fleet's
        other robots); `tinted`: the view draws this robot's twin in its colour (several robots)."""
        self.config = config
        self.name, self.colour = name, colour
        self._host = host
        self.fleet_peers: list[Runtime] = []  # the fleet's other robots (server.fleet.Fleet sets them), drawn in renders
        self.T_base_camera = config.robot.camera_mount.T_base_camera()
        self.T_world_odom_start = config.robot.start_pose.T_world_odom()  # odom's origin in the world, uncorrected
        self.link = link if link is not None else make_link(config, self.T_base_camera)
        link_T_world_odom = getattr(self.link, "T_world_odom", None)  # the simulator knows its start
        if config.link.type == "replay":  # a recording carries the world → odom it was made with
            self.T_world_odom_start = link_T_world_odom
        elif link_T_world_odom is not None and not np.allclose(
            link_T_world_odom.as_matrix(), self.T_world_odom_start.as_matrix(), atol=1e-3
        ):
            log.warning(
                "robot.start_pose %s differs from the simulator's start %s: live points and the twin "
                "will be offset; set robot.start_pose to the route's start",
                self.T_world_odom_start.translation().round(3).tolist(), link_T_world_odom.translation().round(3).tolist(),
            )
        self.poses = PoseBuffer(config.fusion.pose_buffer_s, config.fusion.pose_max_gap_s)
        # The localiser owns T_world_odom(t); its target is built with the scene, in start().
        self.localiser = Localiser(config.localise, None, self.T_world_odom_start, self.T_base_camera, self.poses)
        self.fusion = FusionPipeline(config.fusion, self.T_base_camera, self.localiser.T_world_odom, self.poses)
        self.changes: ChangeMarker | None = None
        self.clouds: Topic[LiveCloud] = Topic("marked_clouds")  # fused clouds, new points marked
        self.arbiter = TeleopArbiter(self.link, config.teleop)
        self.goals = GoalTracker(routes_for(config), link_clock=self.link_now_s)
        configured_route = getattr(config.link, "route", None)  # the simulator drives a study route
        if configured_route in self.goals.status().routes:
            self.goals.select(configured_route)  # active from the start, not only after POST /goals
        self.frames = FrameMeter()
        self.battery: BatteryState | None = None
        self.events: collections.deque[LinkEvent] = collections.deque(maxlen=100)
        # The server's own events (study refusals, trial start states, recorder failures): in the
        # telemetry's event list, the log and the recording.
        self.server_events: Topic[LinkEvent] = Topic("server.events")
        # A viewer short of budget gets the far field thinned from twice the fusion's own voxel upward.
        self.far_voxel_start_m = 2 * max(config.fusion.voxel_size_m, 0.005)
        self.viewer: Viewer | None = host.viewer if host is not None else None  # shared, not owned
        if with_viewer and host is None:
            self.viewer = Viewer(
                # viser checks no Origin, Host or token: loopback only, reached through /viewer/ws.
                config.viewer, "127.0.0.1", config.server.viser_port, self.pose_now, self.goals,
                camera_xyz_m=config.robot.camera_mount.xyz_m, far_voxel_start_m=self.far_voxel_start_m,
                twin_colour=colour if tinted else None,
            )
        # What the viewers draw and the live-points websocket sends: this robot's clouds, or with
        # several robots every robot's combined (`server.fleet.FleetCloud` sets them).
        self.view_clouds: Topic[LiveCloud] = self.clouds
        self.view_last = lambda: self.frames.last
        self._unsubscribe: list = []
        self.scene: GaussianScene | None = None
        self.scene_load_s: float | None = None
        self._renderer: Renderer | None = None
        self._renderer_lock = threading.Lock()
        self.recording = RecordingControl(self)
        self.foxglove = FoxgloveLive(self)
        self.study = None  # a server.study.StudyRunner when serving a study (`rf serve --study`)

    # ------------------------------------------------------------------ lifecycle
    def load_scene(self) -> None:
        """Read (or generate) the configured scene, once; `rf serve` calls it before announcing
        anything, so a missing or corrupt scene file is a one-line error, not a failed start-up."""
        if self.scene_load_s is not None:
            return
        if self._host is not None:  # one scene for the whole fleet, read by the default robot
            self._host.load_scene()
            self.scene, self.scene_load_s = self._host.scene, self._host.scene_load_s
            if self.scene is not None and self.config.localise.enabled and self._host.localiser.target is not None:
                self._use_target(self._host.localiser.target)
            return
        started = time.perf_counter()
        self.scene = load_world_scene(self.config)
        self.scene_load_s = time.perf_counter() - started
        if self.scene is not None:
            log.info("scene: %d Gaussians ready in %.1f s", self.scene.count, self.scene_load_s)
            if self.config.localise.enabled:
                self._build_target()

    def start(self) -> None:
        subs = [
            self.link.odometry.subscribe(self._on_odometry),
            self.link.rgbd.subscribe(self.fusion.submit),
            self.link.points.subscribe(self.fusion.submit),
            self.link.battery.subscribe(self._on_battery),
            self.link.events.subscribe(self.events.append),
            self.fusion.clouds.subscribe(self._on_cloud),
            self.fusion.clouds.subscribe(self.localiser.submit),
            self.clouds.subscribe(self.frames.add),
        ]
        self.load_scene()
        if self.viewer is not None and self._host is None:
            self.viewer.start()
            subs.append(self.view_clouds.subscribe(self.viewer.submit_cloud))
            if self.scene is not None:
                self.viewer.set_scene(to_viser(self.scene))
        elif self.viewer is not None:  # a fleet's other robot: its twin in the shared view
            self.viewer.add_robot(self.name, self.colour, self.pose_now, self.config.robot.camera_mount.xyz_m)
        self._unsubscribe = subs
        self.fusion.start()
        self.localiser.start()
        self.arbiter.start()
        if self.config.record.foxglove_port is not None and self._host is None:  # the default robot's session
            port = self.foxglove.start(self.config.record.foxglove_port)
            log.info("Foxglove live: foxglove-sdk on loopback port %d, reached through /api/v1/foxglove", port)
        if self.config.record.on_start and self._host is None:  # before the link starts: the file has the session's first message
            self.recording.start()
        self.link.provide_map_to_odom(self.localiser.T_world_odom)  # world is REP-105's map
        self.link.start()

    def close(self) -> None:
        self.arbiter.close()  # zero first
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self.link.close()
        self.fusion.close()
        self.localiser.close()
        self.recording.stop()  # after the link and fusion: their last messages are in the file
        self.foxglove.stop()
        if self.viewer is not None and self._host is None:
            self.viewer.close()

    def _build_target(self) -> None:
        """The localiser's registration target from the scene (cached beside a scene file)."""
        cfg = self.config.localise
        self._use_target(build_target(self.scene, cfg.target, self.config.scene.path, self.config.scene.T_world_scene,
                                      cfg.threads))

    def _use_target(self, target) -> None:
        cfg = self.config.localise
        self.localiser.target = target  # before localiser.start(): its worker reads it from then on
        if cfg.changes.enabled:
            self.changes = ChangeMarker(target, cfg.changes, cfg.threads)

    # ------------------------------------------------------------------ listeners
    def _on_cloud(self, cloud: LiveCloud) -> None:
        """Mark the points the splat map does not explain (on the fusion worker), then publish."""
        self.clouds.publish(self.changes.mark(cloud) if self.changes is not None else cloud)

    def _on_odometry(self, odom: Odometry) -> None:
        self.poses.add(odom)
        T_world_base = self.localiser.T_world_odom(odom.stamp_s) @ odom.T_odom_base
        x, y = T_world_base.translation()[:2]
        self.goals.update(float(x), float(y), odom.stamp_s)

    def _on_battery(self, battery: BatteryState) -> None:
        self.battery = battery

    def note(self, kind: str, message: str, level: int = logging.INFO, **data: object) -> LinkEvent:
        """A server event: logged, shown in the telemetry's events and written to the recording."""
        event = LinkEvent(time.time(), kind, message, dict(data))
        log.log(level, "%s", message)
        self.events.append(event)
        self.server_events.publish(event)
        return event

    # ------------------------------------------------------------------ queries
    def link_now_s(self) -> float:
        """Now in the link's clock (the simulator's time when simulated; else the newest odometry
        stamp, the robot's clock, or the wall clock before any arrived)."""
        now_s = getattr(self.link, "now_s", None)
        if now_s is not None:
            return now_s()
        latest = self.poses.latest()
        return latest.stamp_s if latest is not None else time.time()

    def link_lag_s(self) -> float | None:
        """The simulator's lag behind the wall clock (None for other links)."""
        lag_s = getattr(self.link, "lag_s", None)
        return lag_s() if lag_s is not None else None

    def shown_pose_error_m(self) -> float | None:
        """Distance between the pose the operator sees and the ground truth at the same link-clock
        stamp (sim only; else None)."""
        sample = self.shown_pose_sample()
        truth = self.true_pose_at(sample[0]) if sample is not None else None
        return None if truth is None else float(np.hypot(*(sample[1].translation() - truth.translation())[:2]))

    def true_pose_at(self, stamp_s: float) -> vtf.SE3 | None:
        """The link's ground truth `T_world_base` at `stamp_s` (the simulator), else None. A truth
        read "now" beside a pose of another moment differs by the motion between the two (a loaded
        machine's simulator advanced up to 7 simulated seconds while one state was built)."""
        true_pose_at = getattr(self.link, "true_pose_at", None)
        return true_pose_at(stamp_s) if true_pose_at is not None else None

    @property
    def T_world_odom(self) -> vtf.SE3:
        """The map → odom correction in use now (the localiser's; the start pose while it is off)."""
        return self.localiser.T_world_odom()

    def odom_pose_now(self) -> vtf.SE3 | None:
        """`T_odom_base` interpolated to now in the link's clock (the newest sample when now is past
        it: no extrapolation). Not the wall clock: a simulator ahead of or behind it would show a
        pose from another moment."""
        sample = self.odom_pose_sample()
        return None if sample is None else sample[1]

    def odom_pose_sample(self) -> tuple[float, vtf.SE3] | None:
        """(stamp_s, `T_odom_base`): `odom_pose_now` with the link-clock time it is for."""
        now_s = self.link_now_s()
        try:
            return now_s, self.poses.pose_at(now_s)
        except PoseUnavailable:
            latest = self.poses.latest()
            return None if latest is None else (latest.stamp_s, latest.T_odom_base)

    def shown_pose_sample(self) -> tuple[float, vtf.SE3] | None:
        """(stamp_s, `T_world_base`): `pose_now` with the link-clock time it is for."""
        sample = self.odom_pose_sample()
        return None if sample is None else (sample[0], self.localiser.T_world_odom() @ sample[1])

    def pose_now(self) -> vtf.SE3 | None:
        """`T_world_base` now, placed with the localiser's correction: what the operator sees."""
        T_odom_base = self.odom_pose_now()
        return None if T_odom_base is None else self.localiser.T_world_odom() @ T_odom_base

    def raw_pose_now(self) -> vtf.SE3 | None:
        """`T_world_base` from odometry alone (the start pose × odometry), without the correction."""
        T_odom_base = self.odom_pose_now()
        return None if T_odom_base is None else self.T_world_odom_start @ T_odom_base

    def highlight_changes(self) -> bool:
        """Whether live points the map does not explain are drawn highlighted (the 3D view's
        `changes` layer; on without a view)."""
        return self.viewer is None or self.viewer.layers["changes"]

    def render_inputs(self) -> RenderInputs:
        """The latest scene, live cloud and pose for the headless render route (no copies)."""
        owner = self._host or self  # one renderer for the fleet's one scene
        with owner._renderer_lock:  # the renderer's tensors are built on the first render only
            if owner._renderer is None and owner.scene is not None:
                owner._renderer = Renderer(owner.scene)
        cloud = self.view_last()  # every robot's points; the twin and follow camera this robot's
        shown = self.viewer.layers if self.viewer is not None else {}  # the 3D view's switches
        return RenderInputs(
            renderer=owner._renderer,
            points_world=cloud.points_world if cloud else None,
            point_colors=cloud.display_colors(self.highlight_changes()) if cloud else None,
            T_world_base=self.pose_now(),
            follow=self.config.viewer.follow,
            layers=frozenset(name for name in RENDER_LAYERS if shown.get(name, True)),
            goals=goal_markers(self.goals.status()),
            camera_xyz_m=self.config.robot.camera_mount.xyz_m,
            twin_colour=self.colour if self.fleet_peers else None,
            fleet_twins=tuple(FleetTwin(T, peer.colour, peer.config.robot.camera_mount.xyz_m)
                              for peer in self.fleet_peers if (T := peer.pose_now()) is not None),
        )

    def pose_2d(self) -> tuple[float, float, float] | None:
        T = self.pose_now()
        if T is None:
            return None
        x, y = T.translation()[:2]
        return float(x), float(y), yaw_of(T)
