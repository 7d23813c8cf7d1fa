"""Depth frames → coloured world points, placed with the robot's pose at each frame's capture time.

    p_world = T_world_odom(t_frame) · T_odom_base(t_frame) · T_base_camera · p_camera

(or `frame.T_world_camera · p_camera` when the camera tracks itself). A frame whose pose the
`PoseBuffer` cannot give is dropped with a reason, never placed with a guessed pose.

The per-frame work is ordered so the expensive steps touch as few points as possible. For a depth
image with voxels on ("first" mode, the default), one JIT-compiled pass (`image_voxels`) applies the
range limits, back-projects, places in the world and keeps the first pixel (raster order) of each
world voxel with its world point; only those pixels are coloured. Other modes back-project every
kept pixel, then run the voxel step of `voxel` on the (N, 3) points.

`fuse()` runs synchronously on the caller's thread. `start()`/`submit()` run a worker with a small
stamp-ordered queue of frames waiting for their pose (tf2's message filter): odometry that lags the
camera delays each frame by the lag, not the frame rate by it. Each frame is fused as soon as the
odometry covers its capture time; one that waits longer than `wait_for_pose_s` goes to `pose_at`
anyway, which drops it with a reason. The queue holds at most `MAX_WAITING_FRAMES` (beyond, the
oldest is "superseded"). A worker slower than the camera (a big scene's change marking on two
busy cores) would still fuse every frame of that queue, a second behind: of the frames ready at
once, those more than `MAX_BACKLOG_S` older than the newest are superseded too, so what is fused
stays current; what is shown stays latest-wins (the viewer sends only the newest cloud).
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import threading
import time
from typing import Callable

import numpy as np
import viser.transforms as vtf

from rf import voxel
from rf.camera import PinholeCamera
from rf.fusion import camera_model, colour, depth, image_voxels
from rf.fusion.config import FusionConfig
from rf.fusion.errors import FrameDropped, FusionInputError, PoseUnavailable
from rf.fusion.live_cloud import LiveCloud
from rf.fusion.pose_buffer import PoseBuffer
from rf.fusion.trail import FusedFrame, Trail
from rf.links.base import PointCloudFrame, RgbdFrame, Topic

log = logging.getLogger(__name__)

MAX_WAITING_FRAMES = 32  # ~1 s of camera at 30 Hz; beyond it the oldest waiting frame is superseded
MAX_BACKLOG_S = 0.1  # ready frames this much older than the newest ready one are superseded
POLL_S = 0.02  # the worker re-checks its queue this often while the oldest frame waits for odometry


@dataclasses.dataclass(frozen=True)
class _Waiting:
    frame: "RgbdFrame | PointCloudFrame"
    deadline_s: float  # monotonic: past this the frame stops waiting for odometry

    @property
    def self_tracked(self) -> bool:
        return getattr(self.frame, "T_world_camera", None) is not None


@dataclasses.dataclass(frozen=True)
class FusionStats:
    """Counters since the pipeline was made. frames_in = fused + Σ dropped + superseded + in flight."""

    frames_in: int
    fused: int
    superseded: int
    dropped: dict[str, int]  # per reason: pose_not_yet, pose_too_old, pose_empty, pose_gap, bad_input, error, closed
    last_processing_s: float | None
    last_points: int | None  # points of the newest frame in its last published cloud
    mean_points: float | None  # mean of last_points over fused frames


def transform_points(points: np.ndarray, T_a_b: np.ndarray) -> np.ndarray:
    """(N, 3) float32 points in b → (N, 3) float32 in a, for a (4, 4) rigid `T_a_b`.

    Column by column rather than `points @ R.T`: a K=3 BLAS product is slow and spins threads.
    """
    R, t = T_a_b[:3, :3].astype(np.float32), T_a_b[:3, 3].astype(np.float32)
    out = np.empty(points.shape, dtype=np.float32)
    for i in range(3):
        c = points[:, 0] * R[i, 0]  # (N,)
        c += points[:, 1] * R[i, 1]
        c += points[:, 2] * R[i, 2]
        c += t[i]
        out[:, i] = c
    return out


class FusionPipeline:
    """Turns `RgbdFrame`s and `PointCloudFrame`s into `LiveCloud`s in the world frame."""

    def __init__(
        self,
        config: FusionConfig,
        T_base_camera: vtf.SE3,
        T_world_odom: vtf.SE3 | Callable[[float], vtf.SE3],
        poses: PoseBuffer,
    ) -> None:
        """`T_world_odom`: a fixed map → odom pose, or a provider of it at a capture time (the localiser's)."""
        if not isinstance(T_base_camera, vtf.SE3):
            raise FusionInputError(f"T_base_camera must be a viser SE3, not {type(T_base_camera).__name__}")
        if isinstance(T_world_odom, vtf.SE3):
            fixed = T_world_odom
            T_world_odom = lambda stamp_s: fixed  # noqa: E731
        elif not callable(T_world_odom):
            raise FusionInputError(f"T_world_odom must be a viser SE3 or a callable, not {type(T_world_odom).__name__}")
        self.config = config
        self.T_base_camera = T_base_camera
        self.T_world_odom_at: Callable[[float], vtf.SE3] = T_world_odom
        self.poses = poses
        self.clouds: Topic[LiveCloud] = Topic("live_cloud")
        self._trail = Trail(config.trail_frames, config.trail_fade)
        self._trail_lock = threading.Lock()
        # Worker state, guarded by _cond.
        self._cond = threading.Condition()
        self._waiting: list[_Waiting] = []  # oldest capture stamp first
        self._thread: threading.Thread | None = None
        self._closed = False
        # Counters, guarded by _stats_lock.
        self._stats_lock = threading.Lock()
        self._frames_in = 0
        self._fused = 0
        self._superseded = 0
        self._dropped: dict[str, int] = {}
        self._last_processing_s: float | None = None
        self._last_points: int | None = None
        self._points_total = 0

    # ------------------------------------------------------------------ statistics
    @property
    def stats(self) -> FusionStats:
        with self._stats_lock:
            return FusionStats(
                frames_in=self._frames_in,
                fused=self._fused,
                superseded=self._superseded,
                dropped=dict(self._dropped),
                last_processing_s=self._last_processing_s,
                last_points=self._last_points,
                mean_points=self._points_total / self._fused if self._fused else None,
            )

    def _count_drop(self, reason: str) -> None:
        with self._stats_lock:
            self._dropped[reason] = self._dropped.get(reason, 0) + 1

    # ------------------------------------------------------------------ synchronous path
    def fuse(self, frame: RgbdFrame | PointCloudFrame) -> LiveCloud:
        """Process one frame now. Raises `FrameDropped` (no pose) or `FusionInputError` (bad frame)."""
        with self._stats_lock:
            self._frames_in += 1
        return self._process(frame)

    def T_world_camera_at(self, frame: RgbdFrame | PointCloudFrame) -> vtf.SE3:
        """The camera pose a frame is placed with; raises `FrameDropped` when its pose is unknown."""
        if frame.T_world_camera is not None:
            if not isinstance(frame.T_world_camera, vtf.SE3):
                raise FusionInputError(f"T_world_camera must be a viser SE3, not {type(frame.T_world_camera).__name__}")
            return frame.T_world_camera
        try:
            T_odom_base = self.poses.pose_at(frame.stamp_s)
        except PoseUnavailable as e:
            raise FrameDropped(f"pose_{e.reason}", f"frame at t={frame.stamp_s:.6f} not placed: {e}") from e
        T_base_camera = frame.T_base_camera if frame.T_base_camera is not None else self.T_base_camera
        return self.T_world_odom_at(frame.stamp_s) @ T_odom_base @ T_base_camera

    def _process(self, frame: RgbdFrame | PointCloudFrame) -> LiveCloud:
        t0 = time.perf_counter()
        try:
            if not isinstance(frame, (RgbdFrame, PointCloudFrame)):
                raise FusionInputError(f"expected an RgbdFrame or PointCloudFrame, not {type(frame).__name__}")
            T_world_camera = self.T_world_camera_at(frame)
            if isinstance(frame, RgbdFrame):
                points, colors, dropped = self._fuse_rgbd(frame, T_world_camera)
            else:
                points, colors, dropped = self._fuse_points(frame, T_world_camera)
        except FrameDropped as e:
            self._count_drop(e.reason)
            raise
        except FusionInputError:
            self._count_drop("bad_input")
            raise
        for array in (points, colors):  # kept by the trail
            array.setflags(write=False)
        with self._trail_lock:
            pts, cols, ages, cut = self._trail.compose(FusedFrame(points, colors, frame.stamp_s), self.config.max_points)
        for array in (pts, cols, ages):  # may be the trail's own arrays: nobody downstream writes
            array.setflags(write=False)
        dropped["budget"] = cut
        elapsed = time.perf_counter() - t0
        cloud = LiveCloud(pts, cols, ages, float(frame.stamp_s), elapsed, dropped, T_world_camera)
        with self._stats_lock:
            self._fused += 1
            self._last_processing_s = elapsed
            self._last_points = points.shape[0] - cut
            self._points_total += self._last_points
        return cloud

    def _fuse_rgbd(self, frame: RgbdFrame, T_world_camera: vtf.SE3) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
        cam = frame.camera
        scale = float(frame.depth_scale_m)
        d = depth.check_depth(frame.depth, scale, cam.width, cam.height)
        if frame.color is not None:
            colour.check_colour(frame.color, frame.color_order, cam.width, cam.height)
        cfg = self.config
        M = T_world_camera.as_matrix()
        if cfg.voxel_size_m > 0 and cfg.voxel_mode == "first":
            # One JIT pass: range, back-projection, placement and the first pixel of each voxel.
            first, points, readings, kept = image_voxels.first_pixel_per_voxel(
                d, scale, cam, M, cfg.voxel_size_m, cfg.min_range_m, cfg.max_range_m
            )
            dropped = {"invalid": d.size - readings, "out_of_range": readings - kept, "voxel": kept - first.shape[0]}
            z = depth.depth_m_at(d, scale, first)
            return points, self._colour_or_map(self._image_colours(frame, first), points, z), dropped
        mask = depth.depth_mask(d, scale, cfg.min_range_m, cfg.max_range_m)
        dropped = {"invalid": mask.invalid, "out_of_range": mask.out_of_range, "voxel": 0}
        pixels = np.flatnonzero(mask.keep)  # (N,)
        z = depth.depth_m_at(d, scale, pixels)
        points = self._place(cam, pixels, z, M)
        return self._reduce(points, pixels, z, dropped, lambda i: self._image_colours(frame, i))

    @staticmethod
    def _place(cam: PinholeCamera, pixels: np.ndarray, z_m: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
        """(N, 3) float32 world points of the pixels `pixels` (flat raster index) at depths `z_m`."""
        p = np.take(camera_model.ray_grid(cam), pixels, axis=0)  # (N, 3) cached camera-frame rays
        p *= z_m[:, None]  # (N, 3) camera-frame points
        return transform_points(p, T_world_camera)

    def _image_colours(self, frame: RgbdFrame, pixels: np.ndarray) -> np.ndarray | None:
        if frame.color is None:
            return None
        return colour.sample_colours(frame.color, frame.color_order, pixels, frame.camera.width, frame.camera.height)

    def _reduce(
        self,
        points: np.ndarray,
        index: np.ndarray,
        z: np.ndarray,
        dropped: dict[str, int],
        colours_of: Callable[[np.ndarray], np.ndarray | None],
    ) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
        """Voxel step on (N, 3) world points, then colours.

        `index` (N,) says where each point came from (pixel or input row), `z` (N,) its depth;
        `colours_of(index subset)` gives (M, 3) uint8 RGB, or None for the colormap.
        """
        cfg = self.config
        if cfg.voxel_size_m > 0 and points.shape[0]:
            try:
                keys = voxel.voxel_keys(points, cfg.voxel_size_m)  # (N,)
            except voxel.VoxelGridError as e:  # a frame spread over too many voxels: a bad frame, dropped
                raise FusionInputError(str(e)) from e
            if cfg.voxel_mode == "first":
                keep = voxel.voxel_first(keys)  # (M,)
                points, index, z = points[keep], index[keep], z[keep]
            else:  # mean of positions and colours: colour every point first
                cols = self._colour_or_map(colours_of(index), points, z)
                merged = voxel.voxel_mean(keys, np.concatenate([points, cols.astype(np.float32)], axis=1))
                dropped["voxel"] = points.shape[0] - merged.shape[0]
                return np.ascontiguousarray(merged[:, :3]), (merged[:, 3:] + 0.5).astype(np.uint8), dropped
            dropped["voxel"] = keys.shape[0] - keep.shape[0]
        return points, self._colour_or_map(colours_of(index), points, z), dropped

    def _colour_or_map(self, colors: np.ndarray | None, points_world: np.ndarray, z_m: np.ndarray) -> np.ndarray:
        """The sampled colours, or the configured colormap (world height, or depth) when none."""
        if colors is not None:
            return colors
        cfg = self.config
        if cfg.colour_mode == "height":
            lo, hi = cfg.height_colour_range_m
            return colour.colormap_colours(points_world[:, 2], lo, hi)
        return colour.colormap_colours(z_m, cfg.min_range_m, cfg.max_range_m)

    def _fuse_points(self, frame: PointCloudFrame, T_world_camera: vtf.SE3) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
        p = frame.points_camera
        if not isinstance(p, np.ndarray) or p.ndim != 2 or p.shape[1] != 3 or p.dtype.kind != "f":
            raise FusionInputError(f"points_camera must be an (N, 3) float array, got {getattr(p, 'shape', type(p))}")
        c = frame.colors
        if c is not None and (not isinstance(c, np.ndarray) or c.shape != p.shape or c.dtype != np.uint8):
            raise FusionInputError(f"colors must be (N, 3) uint8 matching points, got {getattr(c, 'shape', type(c))}")
        cfg = self.config
        p = p.astype(np.float32, copy=False)
        z = p[:, 2]  # (N,) depth along the optical axis
        finite = np.isfinite(p).all(axis=1) & (z > 0)  # (N,)
        idx = np.flatnonzero(finite & (z >= cfg.min_range_m) & (z <= cfg.max_range_m))  # (K,)
        n_finite = int(np.count_nonzero(finite))
        dropped = {"invalid": p.shape[0] - n_finite, "out_of_range": n_finite - idx.shape[0], "voxel": 0}
        points = transform_points(p[idx], T_world_camera.as_matrix())  # (K, 3) world
        return self._reduce(points, idx, z[idx], dropped, lambda i: None if c is None else np.ascontiguousarray(c[i]))

    # ------------------------------------------------------------------ latest-wins worker
    def start(self) -> None:
        """Start the worker thread (idempotent).

        Compiles the depth-image kernel first (numba; loaded from its disk cache after the first
        run), so the first live frame does not wait for the JIT (see `image_voxels`).
        """
        image_voxels.warm_up()
        with self._cond:
            if self._closed:
                raise RuntimeError("the fusion pipeline is closed")
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="fusion-worker", daemon=True)
                self._thread.start()

    def submit(self, frame: RgbdFrame | PointCloudFrame) -> None:
        """Hand a frame to the worker (a `Topic` listener: returns at once)."""
        with self._stats_lock:
            self._frames_in += 1
        waiting = _Waiting(frame, time.monotonic() + self.config.wait_for_pose_s)
        with self._cond:
            closed = self._closed
            overflow = 0
            if not closed:
                stamps = [w.frame.stamp_s for w in self._waiting]
                self._waiting.insert(bisect.bisect_right(stamps, frame.stamp_s), waiting)
                overflow = max(0, len(self._waiting) - MAX_WAITING_FRAMES)
                del self._waiting[:overflow]
                self._cond.notify_all()
        if closed:
            self._count_drop("closed")
        if overflow:
            with self._stats_lock:
                self._superseded += overflow

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the worker after the frame in progress; frames still waiting are dropped ("closed")."""
        with self._cond:
            self._closed = True
            pending, self._waiting = len(self._waiting), []
            self._cond.notify_all()
            thread = self._thread
        for _ in range(pending):
            self._count_drop("closed")
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def _covered(self, waiting: _Waiting) -> bool:
        return waiting.self_tracked or self.poses.wait_until_covered(waiting.frame.stamp_s, 0.0)

    def _take_ready(self) -> list[RgbdFrame | PointCloudFrame] | None:
        """Block until the oldest waiting frames are ready — pose covered, or waited their time —
        and take them, oldest first; None once closed."""
        while True:
            with self._cond:
                self._cond.wait_for(lambda: bool(self._waiting) or self._closed)
                if self._closed:
                    return None
                oldest = self._waiting[0]
            wait_s = oldest.deadline_s - time.monotonic()
            if wait_s > 0 and not self._covered(oldest):
                # Odometry is stamp-ordered: until the oldest frame is covered no newer one is
                # either. Wait in short steps so a close or a self-tracked frame is seen promptly.
                self.poses.wait_until_covered(oldest.frame.stamp_s, min(POLL_S, wait_s))
            now_s = time.monotonic()
            ready = []
            with self._cond:
                while self._waiting and (self._covered(self._waiting[0]) or now_s >= self._waiting[0].deadline_s):
                    ready.append(self._waiting.pop(0).frame)
            if ready:
                current = [f for f in ready if f.stamp_s >= ready[-1].stamp_s - MAX_BACKLOG_S]
                if len(current) < len(ready):
                    with self._stats_lock:
                        self._superseded += len(ready) - len(current)
                return current

    def _run(self) -> None:
        while True:
            ready = self._take_ready()
            if ready is None:
                return
            # In stamp order; a frame odometry never covered goes to pose_at, which drops it with
            # its reason. What is shown stays latest-wins downstream (the viewer takes the newest).
            for frame in ready:
                self._fuse_in_worker(frame)

    def _fuse_in_worker(self, frame: RgbdFrame | PointCloudFrame) -> None:
        try:
            cloud = self._process(frame)
        except FrameDropped as e:
            log.debug("%s", e)
            return
        except FusionInputError as e:
            log.warning("bad frame dropped: %s", e)
            return
        except Exception:  # a bug must not kill the worker: count it, log it, keep going
            self._count_drop("error")
            log.exception("fusion of a frame failed")
            return
        self.clouds.publish(cloud)
