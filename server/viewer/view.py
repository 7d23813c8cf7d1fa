"""The viser 3D view: registered splats, the live fused cloud, the Burger twin, goals, trail.

The splats go to each client on its own, a preview first (`server/viewer/splat_stream.py`).

One `viser.ViserServer` hosted in the app's process. Per connected client it keeps a camera mode:

- follow: the camera rides behind and above the robot along its heading (`FollowCameraConfig`),
  exponentially smoothed at `camera_rate_hz`; that client's twin is drawn cut in half (only the
  part behind the body's centre) so it does not hide the live points ahead;
- free: viser's own orbit/fly controls; switching to it leaves the camera where it was.

The live cloud is a point-cloud node per client, replaced by a sender thread that takes only the
latest cloud (latest wins, never a queue). Each client has its own `ViewBudget`: the cloud it gets
is thinned near field first to the points that fit its budget and sent at most at the rate the
budget allows (`cloud_rate_hz` at most), and not while the previous send to it still waits for its
network (the `/viewer/ws` relay reports each send to the client's budget).

Several robots (`server.fleet`): the live cloud is every robot's, combined; each other robot
(`add_robot`) has its twin under `/robots/<name>` in its colour, and each view follows the robot
its console drives (`set_camera_mode(..., robot=)`), that robot's twin cut in half in that view.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import logging
import math
import threading
import time
from typing import Callable, Literal

import numpy as np
import uvloop
import viser
import viser.transforms as vtf

from rf.config import ViewerConfig
from rf.fusion.view_budget import VISER_BYTES_PER_POINT, BudgetReport, ViewBudget
from rf.fusion.view_thinning import thin_for_view
from rf.links.base import Topic
from rf.render.cameras import FollowCameraConfig
from rf.render.view import GOAL_RADIUS_M
from rf.robot.burger_mesh import TwinMesh, burger_meshes
from rf.robot.burger_model import BODY_CENTER_X_M
from rf.scene.viser_arrays import ViserSplats
from server.goals import GoalStatus, GoalTracker, goal_markers
from server.viewer.relay_gate import RelayGate
from server.viewer.splat_stream import Detail, SplatStream
from server.viewer.viser_loop import run_on_loop

log = logging.getLogger(__name__)

CameraMode = Literal["follow", "free"]
LAYERS = ("splats", "live", "changes", "twin", "goals", "trail", "grid")  # changes: new points highlighted
MAX_POINT_SIZE_M = 0.2
# viser's start swaps the process's event-loop policy and sys.stdout for its duration: two views
# starting at once (two runtimes in one process) would each restore what the other had swapped in.
_START_LOCK = threading.Lock()


@contextlib.contextmanager
def _uvloop_for_new_loops():
    """Loops made meanwhile are uvloop's. Python 3.11's own socket transport buffers a write in one
    bytearray and deletes what each send took from its front: a 23 MB scene message cost viser's
    loop ~0.1 s of GIL-held copying, a stall of the teleop socket's loop too (bench_remote_link,
    727k scene: the worst event-loop stall 180-270 → 95-115 ms). uvloop queues writes in libuv."""
    previous = asyncio.get_event_loop_policy()
    asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
    try:
        yield
    finally:
        asyncio.set_event_loop_policy(previous)


@dataclasses.dataclass(frozen=True)
class CloudSent:
    """A live cloud handed to viser (for the latency benchmark and the telemetry)."""

    stamp_s: float  # capture time of the frame it came from
    handed_s: float  # perf_counter when `add_point_cloud` returned
    client_id: int
    n_points: int
    payload_bytes: int  # point and colour bytes sent to this client


@dataclasses.dataclass
class _ClientView:
    client: viser.ClientHandle
    budget: ViewBudget  # this client's live-cloud budget
    mode: CameraMode = "free"
    eye: np.ndarray | None = None  # smoothed follow camera, (3,) world metres
    target: np.ndarray | None = None
    twin_cut: bool | None = None  # which twin variant this client shows now
    twin_handles: list = dataclasses.field(default_factory=list)
    follow_robot: str | None = None  # a fleet's other robot this view follows; None: the default robot
    robot_twins: dict = dataclasses.field(default_factory=dict)  # other robot → (cut, its mesh handles)
    console_tag: str | None = None
    mode_dropdown: object | None = None
    live: object | None = None  # this client's live point-cloud handle
    last_cloud_s: float = -math.inf  # perf_counter of its last cloud
    last_cloud_seq: int = -1


class Viewer:
    def __init__(
        self,
        config: ViewerConfig,
        host: str,
        port: int,
        pose_now: Callable[[], vtf.SE3 | None],
        goals: GoalTracker,
        camera_xyz_m: tuple[float, float, float],
        far_voxel_start_m: float,
        twin_colour: tuple[int, int, int] | None = None,
    ) -> None:
        """`twin_colour`: the default robot's colour among several (its twin tinted); None: as built."""
        self.config = config
        self._far_voxel_start_m = far_voxel_start_m
        self.follow: FollowCameraConfig = config.follow
        self._host, self._port = host, port
        self._pose_now = pose_now
        self._goals = goals
        self._twin_full = _tinted(burger_meshes(camera_xyz_m), twin_colour)
        self._twin_cut = _tinted(burger_meshes(camera_xyz_m, cut_x_m=BODY_CENTER_X_M), twin_colour)
        self._robots: dict[str, _OtherRobot] = {}  # a fleet's other robots, by name
        self._lock = threading.Lock()
        # A view's Camera dropdown is set from the trial lock, the REST camera route and the
        # console's relay (which removes it): one at a time, or a value update can reach the
        # browser after the removal ("Tried to update non-existent component").
        self._dropdown_lock = threading.RLock()  # re-entered: a value set calls the dropdown's own callback
        # Held around every change of the shared scene nodes (the live cloud replaced by its sender
        # thread, goals, trail) and of the layer/point-size state, so a view change from REST or
        # the panel never meets a node being replaced, and applies as a whole.
        self._scene_lock = threading.RLock()
        # A twin swap (whole ↔ cut in half) reads the meshes a view shows, removes them and adds the
        # others: as one step, or two threads setting the camera at once removed the same meshes twice.
        self._twin_lock = threading.Lock()
        self._clients: dict[int, _ClientView] = {}
        self._latest_cloud = None
        self._cloud_seq = 0
        self._cloud_ready = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._layers = {name: True for name in LAYERS}
        self._point_size_m = config.point_size_m
        self.camera_lock: CameraMode | None = None  # a study condition's mode: every view, no switching
        self._trail: list[np.ndarray] = []
        self._last_trail_s = 0.0  # monotonic time the trail last grew
        self.cloud_sent: Topic[CloudSent] = Topic("viewer.cloud_sent")
        self.server: viser.ViserServer | None = None
        self.relay_gate = RelayGate()
        self._splats = SplatStream(config.scene_preview_gaussians, config.splat_pack_scale,
                                   visible=lambda: self._layers["splats"])
        self._view_by_port: dict[int, _ClientView] = {}  # the relay's upstream port → that client's view

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        # viser prints a panel with its own URL even when not verbose: that page is a 3D view with
        # none of the console's controls, reachable only through the relay, so it is not announced.
        banner = io.StringIO()
        with _START_LOCK, _uvloop_for_new_loops(), contextlib.redirect_stdout(banner):  # viser makes its loop in its own thread, and waits for it
            server = viser.ViserServer(host=self._host, port=self._port, label="Reality Fusion", verbose=False)
        log.debug("viser on loopback port %d (the console's relay: /viewer/ws); its banner: %s",
                  server.get_port(), banner.getvalue().strip())
        self.relay_gate.install(server)  # viser answers /viewer/ws's sockets only; no share tunnel
        self.server = server
        server.scene.set_up_direction("+z")
        server.initial_camera.position = self.config.initial_eye_m
        server.initial_camera.look_at = self.config.initial_target_m
        server.gui.configure_theme(
            dark_mode=True, control_layout="floating", show_share_button=False, show_logo=False,
            brand_color=(230, 120, 30),
        )
        # The console holds every control: viser's own panel (scene tree, canvas tools) stays
        # minimised in the free strip right of the console's telemetry, covering none of its panels.
        server.gui.main_panel.float(x=324, y=12)
        server.gui.main_panel.minimize()
        self._grid = server.scene.add_grid(
            "/grid", width=8.0, height=8.0, cell_size=0.25, section_size=1.0, plane="xy",
            cell_color=(70, 72, 80), section_color=(110, 112, 120), position=(0.0, 0.0, -0.002),
        )
        self._twin_root = server.scene.add_frame("/twin", show_axes=False)
        self._goal_handles: list = []
        self._trail_handle = None
        self._goals.changed.subscribe(lambda status: self._draw_goals(status))
        self._draw_goals(self._goals.status())
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        for target, name in ((self._camera_loop, "viewer-camera"), (self._cloud_loop, "viewer-cloud")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def add_robot(self, name: str, colour: tuple[int, int, int], pose_now: Callable[[], vtf.SE3 | None],
                  camera_xyz_m: tuple[float, float, float]) -> None:
        """Show another robot of the fleet: its twin in `colour` at `pose_now()` in every view (after `start`)."""
        robot = _OtherRobot(name, pose_now, _tinted(burger_meshes(camera_xyz_m), colour),
                            _tinted(burger_meshes(camera_xyz_m, cut_x_m=BODY_CENTER_X_M), colour))
        assert self.server is not None, "add_robot after start"
        robot.root = self.server.scene.add_frame(f"/robots/{name}", show_axes=False, visible=self._layers["twin"])
        with self._lock:
            self._robots[name] = robot
        with self._twin_lock:
            for view in self.clients().values():
                self._show_robot_twin(view, robot)

    def close(self) -> None:
        self._stop.set()
        self._cloud_ready.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self.server is not None:
            self.server.stop()

    @property
    def port(self) -> int:
        assert self.server is not None
        return self.server.get_port()

    # ------------------------------------------------------------------ scene
    def set_scene(self, splats: ViserSplats) -> None:
        """Show the registered splats (world frame) in every view: a preview first, then all of them."""
        self._splats.set_scene(splats)

    def submit_cloud(self, cloud) -> None:
        """Take a `LiveCloud` (points_world (N, 3) float32, colors (N, 3) uint8); latest wins."""
        with self._lock:
            self._latest_cloud = cloud
            self._cloud_seq += 1
        self._cloud_ready.set()

    def _cloud_loop(self) -> None:
        while not self._stop.is_set():
            wait_s = self._send_due_clouds()
            # Woken by a new cloud, or when the next client's period is up (a client short of budget
            # or still busy is asked again then).
            self._cloud_ready.wait(timeout=wait_s)
            self._cloud_ready.clear()

    def _send_due_clouds(self) -> float:
        """Send the latest cloud to every client that is due and not busy; seconds until the next check."""
        with self._lock:
            cloud, seq = self._latest_cloud, self._cloud_seq
        if cloud is None or self.server is None:
            return 0.5
        next_s = 0.5
        for view in self.clients().values():
            if view.last_cloud_seq == seq:
                continue
            if view.budget.busy() or self._splats.loading(view.client.client_id):
                next_s = min(next_s, 0.005)
                continue
            plan = view.budget.plan(len(cloud))
            due_in_s = view.last_cloud_s + plan.period_s - time.perf_counter()
            if due_in_s > 0:
                next_s = min(next_s, due_in_s)
                continue
            try:
                with self._scene_lock:
                    self._send_cloud(view, cloud, seq, plan.max_points)
            except Exception:
                log.exception("sending the live cloud to client %d failed", view.client.client_id)
        return next_s

    def _send_cloud(self, view: _ClientView, cloud, seq: int, max_points: int) -> None:
        thinned = thin_for_view(cloud, max_points, self.config.near_field_m, self._far_voxel_start_m)
        colors = cloud.display_colors(self._layers["changes"])  # (N, 3) uint8
        points = cloud.points_world if thinned.keep is None else cloud.points_world[thinned.keep]
        colors = colors if thinned.keep is None else colors[thinned.keep]
        view.last_cloud_s, view.last_cloud_seq = time.perf_counter(), seq
        n = len(points)
        if n == 0:  # nothing in range: show nothing (three.js cannot bound an empty cloud)
            if view.live is not None:
                view.live.remove()
                view.live = None
        else:
            view.live = view.client.scene.add_point_cloud(
                "/live",
                points=np.ascontiguousarray(points, dtype=np.float32),
                colors=np.ascontiguousarray(colors, dtype=np.uint8),
                point_size=self._point_size_m,
                point_shape="rounded",
                precision="float16",
                visible=self._layers["live"],
            )
        view.budget.sent(n, thinned.far_voxel_m)
        self.cloud_sent.publish(CloudSent(cloud.stamp_s, time.perf_counter(), view.client.client_id, n, n * VISER_BYTES_PER_POINT))

    # ------------------------------------------------------------------ per-client budgets
    def attach_relay(self, upstream_port: int, console_tag: str | None) -> ViewBudget | None:
        """The budget of the view the relay reaches viser from `upstream_port`, None until viser has
        taken that connection. `console_tag` (from the view's URL) marks the view as that console's:
        the console's Follow/Free is then its one camera control, not a second one in viser's panel."""
        with self._lock:
            view = self._view_by_port.get(upstream_port)
        if view is None:
            return None
        if console_tag and view.console_tag is None:
            view.console_tag = console_tag
            with self._dropdown_lock:
                dropdown, view.mode_dropdown = view.mode_dropdown, None
                if dropdown is not None:
                    dropdown.remove()
        return view.budget

    def budget_reports(self, client_ids: list[int]) -> dict[int, BudgetReport]:
        views = self.clients()
        return {cid: views[cid].budget.report() for cid in client_ids if cid in views}

    def scene_progress(self, client_id: int) -> tuple[int, int]:
        """(Gaussians this view has, Gaussians in the scene): fewer while it shows the preview."""
        return self._splats.progress(client_id)

    def splat_detail(self, client_id: int) -> Detail:
        return self._splats.detail(client_id)

    def set_splat_detail(self, client_ids: list[int], detail: Detail) -> None:
        """These views show the whole scene, or only its preview (`SplatStream.set_detail`)."""
        for cid in client_ids:
            try:
                self._splats.set_detail(cid, detail)
            except KeyError:  # gone meanwhile
                pass

    def set_budget_override(self, client_ids: list[int], mbps: float | None) -> None:
        """The operator's own ceiling for these clients' live clouds (Mbit/s); None: the configured one."""
        views = self.clients()
        for cid in client_ids:
            if cid in views:
                views[cid].budget.set_override(mbps)

    # ------------------------------------------------------------------ goals and trail
    def _draw_goals(self, status: GoalStatus) -> None:
        with self._scene_lock:
            self._draw_goals_locked(status)

    def _draw_goals_locked(self, status: GoalStatus) -> None:
        if self.server is None:
            return
        for handle in reversed(self._goal_handles):  # a label before its marker: removing a node removes its children
            handle.remove()
        self._goal_handles = []
        if status.active_route is None:
            return
        for i, (x, y, color) in enumerate(goal_markers(status)):  # the same markers as /api/v1/render
            self._goal_handles.append(
                self.server.scene.add_cylinder(
                    f"/goals/T{i + 1}", radius=GOAL_RADIUS_M, height=0.01, color=color, opacity=0.85,
                    position=(x, y, 0.005), wxyz=(1.0, 0.0, 0.0, 0.0), cast_shadow=False,
                    visible=self._layers["goals"],
                )
            )
            self._goal_handles.append(
                self.server.scene.add_label(f"/goals/T{i + 1}/label", f"T{i + 1}", position=(0, 0, 0.12),
                                            visible=self._layers["goals"])
            )

    def _update_trail(self, xyz: np.ndarray) -> None:
        if self.config.trail_length == 0:
            return
        with self._scene_lock:  # clear_trail may empty it meanwhile
            if self._trail and np.linalg.norm(self._trail[-1] - xyz) < 0.02:
                return
            self._trail.append(xyz.copy())
            self._trail = self._trail[-self.config.trail_length:]
            if len(self._trail) < 2:
                return
            path = np.asarray(self._trail, dtype=np.float32) + np.array([0, 0, 0.004], np.float32)  # (T, 3)
            segments = np.stack([path[:-1], path[1:]], axis=1)  # (T-1, 2, 3)
            self._trail_handle = self.server.scene.add_line_segments(
                "/trail", segments, colors=(255, 160, 60), thickness=3.0, thickness_units="screen",
                visible=self._layers["trail"],
            )

    def clear_trail(self) -> None:
        """Forget the driven path (a study trial starts with none behind the robot)."""
        with self._scene_lock:
            self._trail = []
            if self._trail_handle is not None:
                self._trail_handle.remove()
                self._trail_handle = None

    # ------------------------------------------------------------------ layers and GUI state
    def update_view(self, layers: dict[str, bool], point_size_m: float | None = None) -> None:
        """Apply layer visibility and point size together (all checked first: all or nothing)."""
        for name in layers:
            if name not in LAYERS:
                raise KeyError(f"no layer {name!r}; layers: {list(LAYERS)}")
        if point_size_m is not None:
            _check_point_size(point_size_m)
        with self._scene_lock:
            for name, visible in layers.items():
                self.set_layer(name, visible)
            if point_size_m is not None:
                self.set_point_size(point_size_m)

    def set_layer(self, name: str, visible: bool) -> None:
        if name not in LAYERS:
            raise KeyError(f"no layer {name!r}; layers: {list(LAYERS)}")
        with self._scene_lock:
            self._set_layer_locked(name, bool(visible))

    def _set_layer_locked(self, name: str, visible: bool) -> None:
        self._layers[name] = visible
        handles = {
            "splats": self._splats.handles(), "live": [view.live for view in self.clients().values()], "grid": [self._grid],
            "trail": [self._trail_handle], "goals": self._goal_handles,
        }
        if name == "twin":
            self._twin_root.visible = visible
            for robot in list(self._robots.values()):
                robot.root.visible = visible
        for handle in handles.get(name, []):
            if handle is not None:
                handle.visible = visible

    @property
    def layers(self) -> dict[str, bool]:
        return dict(self._layers)

    @property
    def point_size_m(self) -> float:
        return self._point_size_m

    def set_point_size(self, size_m: float) -> None:
        """Live point size in metres, finite and in (0, MAX_POINT_SIZE_M]; anything else is refused."""
        _check_point_size(size_m)
        with self._scene_lock:
            self._point_size_m = float(size_m)
            for view in self.clients().values():
                if view.live is not None:
                    view.live.point_size = self._point_size_m

    # ------------------------------------------------------------------ clients and cameras
    def _on_connect(self, client: viser.ClientHandle) -> None:
        view = _ClientView(client, ViewBudget.of(self.config))
        port = _client_port(self.server, client.client_id)
        with self._lock:
            self._clients[client.client_id] = view
            if port is not None:
                self._view_by_port[port] = view
        client.camera.up_direction = (0.0, 0.0, 1.0)
        with self._lock:
            robots = list(self._robots.values())
        with self._twin_lock:
            self._show_twin(view, cut=False)
            for robot in robots:
                self._show_robot_twin(view, robot)
        # Made in the locked mode, if any: an update right after the add could outlive them both in
        # viser's send buffer (a console's relay removes the dropdown at once: the browser then saw
        # "Tried to update non-existent component").
        dropdown = client.gui.add_dropdown("Camera", ("free", "follow"), initial_value=self.camera_lock or "free", order=-1.0,
                                           hint="follow: behind the robot; free: orbit and fly")
        dropdown.on_update(lambda _: self._apply_mode_dropdown(client.client_id, dropdown))
        view.mode_dropdown = dropdown
        if self.camera_lock is not None:
            self.set_camera_mode(client.client_id, self.camera_lock)
        self._splats.add_client(client)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self._splats.remove_client(client.client_id)
        with self._lock:
            view = self._clients.pop(client.client_id, None)
            self._view_by_port = {p: v for p, v in self._view_by_port.items() if v is not view}

    def _show_twin(self, view: _ClientView, cut: bool) -> None:
        """The default robot's twin in this view, whole or cut in half (caller holds `_twin_lock`)."""
        if view.twin_cut == cut:
            return
        for handle in view.twin_handles:
            handle.remove()
        meshes: list[TwinMesh] = self._twin_cut if cut else self._twin_full
        view.twin_handles = [
            view.client.scene.add_mesh_simple(
                f"/twin/{mesh.name}", mesh.vertices, mesh.faces, color=mesh.color, flat_shading=True,
                cast_shadow=False, receive_shadow=False,
            )
            for mesh in meshes
        ]
        view.twin_cut = cut

    def _show_robot_twin(self, view: _ClientView, robot: "_OtherRobot") -> None:
        """Another robot's twin in this view: cut in half while the view follows it (caller holds `_twin_lock`)."""
        cut = view.mode == "follow" and view.follow_robot == robot.name
        shown = view.robot_twins.get(robot.name)
        if shown is not None and shown[0] == cut:
            return
        for handle in shown[1] if shown is not None else []:
            handle.remove()
        view.robot_twins[robot.name] = (cut, [
            view.client.scene.add_mesh_simple(
                f"/robots/{robot.name}/{mesh.name}", mesh.vertices, mesh.faces, color=mesh.color, flat_shading=True,
                cast_shadow=False, receive_shadow=False,
            )
            for mesh in (robot.cut if cut else robot.full)
        ])

    def clients(self) -> dict[int, _ClientView]:
        with self._lock:
            return dict(self._clients)

    def client_ids_for_tag(self, tag: str) -> list[int]:
        return [cid for cid, view in self.clients().items() if view.console_tag == tag]

    def _apply_mode_dropdown(self, client_id: int, dropdown) -> None:
        # viser does not hold a dropdown to its options: a client can send any value.
        view = self.clients().get(client_id)
        if self.camera_lock is not None and dropdown.value != self.camera_lock:
            self._snap_dropdown(view, dropdown, self.camera_lock)  # locked by the study: the pick snaps back
            return
        try:  # the panel's own switch keeps the robot the view follows
            self.set_camera_mode(client_id, dropdown.value, view.follow_robot if view is not None else None)
        except (KeyError, ValueError):
            if view is not None:
                self._snap_dropdown(view, dropdown, view.mode)

    def _snap_dropdown(self, view: _ClientView | None, dropdown, mode: CameraMode) -> None:
        with self._dropdown_lock:
            if view is not None and view.mode_dropdown is dropdown:  # not removed meanwhile
                dropdown.value = mode

    def lock_camera(self, mode: CameraMode | None) -> None:
        """Force `mode` on every view (now and on connect) and refuse switching; None unlocks."""
        self.camera_lock = mode
        if mode is not None:
            for client_id in self.clients():
                self.set_camera_mode(client_id, mode)

    def set_camera_mode(self, client_id: int, mode: CameraMode, robot: str | None = None) -> None:
        """`robot`: which robot a follow camera follows (a fleet's other robot by name; None: the
        default robot, also the one this view's `add_robot`-less server has)."""
        if mode not in ("follow", "free"):
            raise ValueError(f"camera mode must be 'follow' or 'free', not {mode!r}")
        with self._lock:
            view = self._clients.get(client_id)
            robots = dict(self._robots)
        if view is None:
            raise KeyError(f"no viewer client {client_id}")
        if robot is not None and robot not in robots:
            robot = None  # the default robot (a name the routes have checked is one of the fleet's)
        with self._twin_lock:  # the mode and the twins it shows as one step: the last call wins both
            if mode == "follow" and (view.mode != "follow" or view.follow_robot != robot):
                view.eye = np.asarray(view.client.camera.position, dtype=np.float64)
                view.target = np.asarray(view.client.camera.look_at, dtype=np.float64)
            view.mode = mode
            view.follow_robot = robot
            self._show_twin(view, cut=(mode == "follow" and robot is None))
            for other in robots.values():
                self._show_robot_twin(view, other)
        with self._dropdown_lock:
            if view.mode_dropdown is not None and view.mode_dropdown.value != mode:
                view.mode_dropdown.value = mode

    def _camera_loop(self) -> None:
        period_s = 1.0 / self.config.camera_rate_hz
        tau_s = self.config.follow_smoothing_s
        alpha = 1.0 if tau_s == 0 else 1.0 - math.exp(-period_s / tau_s)
        while not self._stop.wait(period_s):
            try:
                T_world_base = self._pose_now()
                server = self.server
                with self._lock:
                    robots = dict(self._robots)
                others = {name: robot.pose_now() for name, robot in robots.items()}
                if server is None or (T_world_base is None and all(T is None for T in others.values())):
                    continue  # each robot's twin moves from its own first pose, not the default robot's
                # On viser's loop, not this thread: viser's buffers are not safe to wake from here
                # (server.viewer.viser_loop).
                run_on_loop(server.get_event_loop(), lambda: self._camera_tick(T_world_base, alpha, others))
            except Exception:  # one bad frame of the view must not end the loop
                log.exception("viewer camera update failed")

    def _camera_tick(self, T_world_base: vtf.SE3 | None, alpha: float, others: dict[str, vtf.SE3 | None] | None = None) -> None:
        """Twin poses, trail and follow cameras for one camera period (on viser's event loop);
        `T_world_base` None: the default robot has no pose yet (the others' twins still move)."""
        if T_world_base is not None:
            self._twin_root.wxyz = T_world_base.rotation().wxyz
            self._twin_root.position = T_world_base.translation()
        others = others or {}
        for name, T_world_other in others.items():
            robot = self._robots.get(name)
            if robot is not None and T_world_other is not None:
                robot.root.wxyz = T_world_other.rotation().wxyz
                robot.root.position = T_world_other.translation()
        now_s = time.monotonic()
        if T_world_base is not None and now_s - self._last_trail_s > 0.2:
            self._last_trail_s = now_s
            self._update_trail(np.asarray(T_world_base.translation(), dtype=np.float64))
        eye_target = {} if T_world_base is None else {None: self.follow.eye_and_target(T_world_base)}
        eye_target.update({name: self.follow.eye_and_target(T) for name, T in others.items() if T is not None})
        for view in self.clients().values():
            if view.mode != "follow" or view.follow_robot not in eye_target:
                continue
            eye, target = eye_target[view.follow_robot]
            if view.eye is None or view.target is None:
                view.eye, view.target = eye, target
            view.eye = view.eye + alpha * (eye - view.eye)
            view.target = view.target + alpha * (target - view.target)
            with view.client.atomic():
                view.client.camera.position = view.eye
                view.client.camera.look_at = view.target


@dataclasses.dataclass
class _OtherRobot:
    """A fleet's robot besides the default one, as the view draws it."""

    name: str
    pose_now: Callable[[], vtf.SE3 | None]
    full: list[TwinMesh]
    cut: list[TwinMesh]
    root: object | None = None  # its frame in the shared scene (the twin's meshes are per view under it)


def _tinted(meshes: list[TwinMesh], colour: tuple[int, int, int] | None) -> list[TwinMesh]:
    """The twin's meshes blended half-way toward `colour` (None: unchanged), so each robot reads as its own."""
    if colour is None:
        return meshes
    return [dataclasses.replace(m, color=tuple(int(0.5 * a + 0.5 * b) for a, b in zip(m.color, colour))) for m in meshes]


def _client_port(server: viser.ViserServer | None, client_id: int) -> int | None:
    """The TCP port a viser client connected from (the relay's upstream socket), or None.

    viser (1.1) hands callbacks no address; its websocket server keeps the connection per client id
    privately. tests/test_view_budget.py fails if this stops finding it."""
    try:
        connection = server._websock_server._live_connections[client_id]  # noqa: SLF001
        return int(connection.remote_address[1])
    except (AttributeError, KeyError, TypeError, IndexError):
        return None


def _check_point_size(size_m: float) -> None:
    if not (isinstance(size_m, (int, float)) and math.isfinite(size_m) and 0.0 < size_m <= MAX_POINT_SIZE_M):
        raise ValueError(f"point size must be a finite number of metres in (0, {MAX_POINT_SIZE_M}], not {size_m!r}")
