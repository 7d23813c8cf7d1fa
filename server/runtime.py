"""Everything one served robot needs, wired together: link → pose buffer, fusion, arbiter, viewer.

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

from rf.config import AppConfig
from rf.frames import yaw_of
from rf.fusion import FusionPipeline, LiveCloud, PoseBuffer, PoseUnavailable
from rf.links.base import BatteryState, LinkEvent, Odometry, RobotLink, Topic
from rf.localise import ChangeMarker, Localiser, build_target
from rf.robot import TeleopArbiter
from server.goals import GoalTracker
from rf.render.renderer import Renderer
from rf.render.view import RenderInputs
from rf.scene.gaussians import GaussianScene
from rf.scene.viser_arrays import to_viser
from server.scene_source import load_world_scene, make_link, routes_for
from server.viewer.gui import build_shared_gui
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
    def __init__(self, config: AppConfig, link: RobotLink | None = None, with_viewer: bool = True) -> None:
        self.config = config
        self.T_base_camera = config.robot.camera_mount.T_base_camera()
        self.T_world_odom_start = config.robot.start_pose.T_world_odom()  # odom's origin in the world, uncorrected
        self.link = link if link is not None else make_link(config, self.T_base_camera)
        link_T_world_odom = getattr(self.link, "T_world_odom", None)  # the simulator knows its start
        if link_T_world_odom is not None and not np.allclose(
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
        self.target_build_s: float | None = None
        self.arbiter = TeleopArbiter(self.link, config.teleop)
        self.goals = GoalTracker(routes_for(config))
        self.frames = FrameMeter()
        self.battery: BatteryState | None = None
        self.events: collections.deque[LinkEvent] = collections.deque(maxlen=100)
        self.viewer: Viewer | None = None
        if with_viewer:
            mount = config.robot.camera_mount
            self.viewer = Viewer(
                config.viewer, config.server.host, config.server.viser_port, self.pose_now, self.goals,
                camera_xyz_m=(mount.forward_m, mount.left_m, mount.up_m),
            )
            # The viser panel has no token check: it may reset the e-stop and change caps only where
            # the REST API needs no token either (loopback with no token configured).
            open_admin = config.server.loopback and not config.server.resolved_token()
            self.viewer.gui_hooks.append(lambda server, viewer: build_shared_gui(server, viewer, self.arbiter, open_admin))
        self._unsubscribe: list = []
        self.scene: GaussianScene | None = None
        self.scene_load_s: float | None = None
        self._renderer: Renderer | None = None
        self._renderer_lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle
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
        started = time.perf_counter()
        self.scene = load_world_scene(self.config)
        self.scene_load_s = time.perf_counter() - started
        if self.scene is not None:
            log.info("scene: %d Gaussians ready in %.1f s", self.scene.count, self.scene_load_s)
            if self.config.localise.enabled:
                self._build_target()
        if self.viewer is not None:
            self.viewer.start()
            subs.append(self.clouds.subscribe(self.viewer.submit_cloud))
            if self.scene is not None:
                arrays = to_viser(self.scene)
                self.viewer.set_scene(arrays.centers, arrays.covariances, arrays.rgbs, arrays.opacities)
        self._unsubscribe = subs
        self.fusion.start()
        self.localiser.start()
        self.arbiter.start()
        self.link.start()

    def close(self) -> None:
        self.arbiter.close()  # zero first
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self.link.close()
        self.fusion.close()
        self.localiser.close()
        if self.viewer is not None:
            self.viewer.close()

    def _build_target(self) -> None:
        """The localiser's registration target from the scene (cached beside a scene file)."""
        cfg = self.config.localise
        started = time.perf_counter()
        target = build_target(self.scene, cfg.target, self.config.scene.path, self.config.scene.T_world_scene, cfg.threads)
        self.target_build_s = time.perf_counter() - started
        self.localiser.target = target  # before localiser.start(): its worker reads it from then on
        if cfg.changes.enabled:
            self.changes = ChangeMarker(target, cfg.changes)

    # ------------------------------------------------------------------ listeners
    def _on_cloud(self, cloud: LiveCloud) -> None:
        """Mark the points the splat map does not explain (on the fusion worker), then publish."""
        self.clouds.publish(self.changes.mark(cloud) if self.changes is not None else cloud)

    def _on_odometry(self, odom: Odometry) -> None:
        self.poses.add(odom)
        T_world_base = self.localiser.T_world_odom(odom.stamp_s) @ odom.T_odom_base
        x, y = T_world_base.translation()[:2]
        self.goals.update(float(x), float(y))

    def _on_battery(self, battery: BatteryState) -> None:
        self.battery = battery

    # ------------------------------------------------------------------ queries
    def odom_pose_now(self) -> vtf.SE3 | None:
        """`T_odom_base` interpolated to now (the newest sample when now is past it: no extrapolation)."""
        try:
            return self.poses.pose_at(time.time())
        except PoseUnavailable:
            latest = self.poses.latest()
            return None if latest is None else latest.T_odom_base

    def pose_now(self) -> vtf.SE3 | None:
        """`T_world_base` now, placed with the localiser's correction: what the operator sees."""
        T_odom_base = self.odom_pose_now()
        return None if T_odom_base is None else self.localiser.T_world_odom() @ T_odom_base

    def raw_pose_now(self) -> vtf.SE3 | None:
        """`T_world_base` from odometry alone (the start pose × odometry), without the correction."""
        T_odom_base = self.odom_pose_now()
        return None if T_odom_base is None else self.T_world_odom_start @ T_odom_base

    def render_inputs(self) -> RenderInputs:
        """The latest scene, live cloud and pose for the headless render route (no copies)."""
        with self._renderer_lock:  # the renderer's tensors are built on the first render only
            if self._renderer is None and self.scene is not None:
                self._renderer = Renderer(self.scene)
        cloud = self.frames.last
        return RenderInputs(
            renderer=self._renderer,
            points_world=cloud.points_world if cloud else None,
            point_colors=cloud.display_colors(self.viewer is None or self.viewer.layers["changes"]) if cloud else None,
            T_world_base=self.pose_now(),
            follow=self.config.viewer.follow,
        )

    def pose_2d(self) -> tuple[float, float, float] | None:
        T = self.pose_now()
        if T is None:
            return None
        x, y = T.translation()[:2]
        return float(x), float(y), yaw_of(T)
