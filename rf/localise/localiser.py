"""`Localiser`: registers fused live frames to the splat map and owns `T_world_odom(t)` (map → odom).

Each accepted frame (at most `rate_hz`): its newest points are taken back into the odom frame
(`T_odom_camera · T_world_camera⁻¹`, both known from the cloud and the pose buffer), thinned and
given covariances by small_gicp, and aligned to the target over (x, y, yaw) by the ground-plane
GICP of `planar_gicp`, seeded with the current estimate. Then it is gated:

- refused (status `lost`, the last good correction kept) when the fit did not converge, the inlier
  share (points within `inlier_m` of the map after alignment) is below `min_fitness`, there are
  too few points, or the robot would jump more than `max_jump_m`;
- along a direction whose registration information is below `min_information` — a blank wall, a
  corridor — the estimate does not move (status `degenerate`);
- otherwise the estimate takes the registration (status `tracking`).

What everyone sees, `T_world_odom()`, follows the estimate with a first-order lag of `smoothing_s`,
its motion at the robot bounded by `max_rate_mps` and `max_rate_rps`: no teleporting twin.

`submit(cloud)` hands a cloud to a latest-wins worker (a `Topic` listener: it returns at once, so
neither the fusion worker nor any command waits for a registration); `process(cloud)` does the
same synchronously (tests, benchmarks).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Literal

import numpy as np
import small_gicp
import viser.transforms as vtf

from rf.fusion.errors import PoseUnavailable
from rf.fusion.live_cloud import LiveCloud
from rf.fusion.pipeline import transform_points
from rf.fusion.pose_buffer import PoseBuffer
from rf.latest_worker import LatestWorker
from rf.localise.config import LocaliseConfig
from rf.localise.planar import apply_at, delta_at, limit, planar
from rf.localise.planar_gicp import align_planar
from rf.localise.target import RegistrationTarget


Status = Literal["tracking", "degenerate", "lost", "off"]


@dataclasses.dataclass(frozen=True)
class Registration:
    """One registration's outcome (before the smoothing)."""

    stamp_s: float
    status: Status
    reason: str  # why it was refused or held back; "" when tracking
    fitness: float | None  # inlier share after alignment, 0..1
    information_min: float | None  # smallest eigenvalue of the horizontal translation information, 1/m²
    points: int  # thinned source points
    duration_s: float


@dataclasses.dataclass(frozen=True)
class LocaliserState:
    """What the state API shows. `T_world_odom` is the correction everyone uses."""

    status: Status
    reason: str
    T_world_odom: vtf.SE3
    fitness: float | None
    information_min: float | None
    last_good_stamp_s: float | None
    registrations: int
    accepted: int
    last_duration_s: float | None


def prepare_source(points: np.ndarray, cfg: LocaliseConfig) -> small_gicp.PointCloud:
    """(N, 3) live points → small_gicp's cloud: thinned on `source_voxel_m`, with covariances."""
    source = small_gicp.voxelgrid_sampling(np.asarray(points, dtype=np.float64), cfg.source_voxel_m, cfg.threads)
    if source.size() >= cfg.target.neighbours:
        small_gicp.estimate_covariances(source, num_neighbors=cfg.target.neighbours, num_threads=cfg.threads)
    return source


class Localiser:
    def __init__(
        self,
        config: LocaliseConfig,
        target: RegistrationTarget | None,
        T_world_odom_start: vtf.SE3,
        T_base_camera: vtf.SE3,
        poses: PoseBuffer,
    ) -> None:
        self.config = config
        self.target = target
        self.T_start = planar(T_world_odom_start)
        self.T_base_camera = T_base_camera
        self.poses = poses
        self._lock = threading.Lock()  # guards the estimate, the shown correction and the counters
        self._T_est = self.T_start
        self._T_shown = self.T_start
        self._last_stamp_s: float | None = None  # last frame registered
        self._last_good_s: float | None = None
        self._last: Registration | None = None
        self._registrations = 0
        self._accepted = 0
        self._not_before_s: float | None = None  # frames captured earlier are skipped (see reset)
        self._worker: LatestWorker[LiveCloud] = LatestWorker(self.process, "localiser")

    @property
    def active(self) -> bool:
        return self.config.enabled and self.target is not None

    # ------------------------------------------------------------------ what everyone reads
    def T_world_odom(self, stamp_s: float | None = None) -> vtf.SE3:
        """The map → odom correction to place the robot and its points with (stamp: any; the
        correction moves slowly, so the newest one serves every recent capture time)."""
        return self._T_shown

    def state(self) -> LocaliserState:
        with self._lock:
            last = self._last
            status: Status = "off" if not self.active else (last.status if last else "lost")
            reason = "localise.enabled is false" if not self.config.enabled else (
                "no splat map to register to" if self.target is None else (last.reason if last else "no frame registered yet"))
            return LocaliserState(
                status=status,
                reason=reason,
                T_world_odom=self._T_shown,
                fitness=last.fitness if last else None,
                information_min=last.information_min if last else None,
                last_good_stamp_s=self._last_good_s,
                registrations=self._registrations,
                accepted=self._accepted,
                last_duration_s=last.duration_s if last else None,
            )

    def reset(self, T_world_odom: vtf.SE3 | None = None, not_before_s: float | None = None) -> None:
        """Back to the configured start pose (the operator put the robot back, or tracking went wrong),
        or to `T_world_odom` (a study trial: the robot placed at its route's start).

        Frames captured before `not_before_s` (link clock) are not registered afterwards: they saw
        the robot where it was before it was moved, and would bring the old correction back.
        """
        with self._lock:
            self._T_est = self._T_shown = self.T_start if T_world_odom is None else planar(T_world_odom)
            self._last_good_s = None
            self._last = None
            self._last_stamp_s = None
            self._not_before_s = not_before_s

    # ------------------------------------------------------------------ registration
    def process(self, cloud: LiveCloud) -> Registration | None:
        """Register `cloud`'s newest frame now; None when skipped (off, decimated, no pose)."""
        if not self.active:
            return None
        with self._lock:
            last, not_before_s = self._last_stamp_s, self._not_before_s
        if not_before_s is not None and cloud.stamp_s < not_before_s:
            return None
        if last is not None and 0.0 <= cloud.stamp_s - last < 0.95 / self.config.rate_hz:  # 5 %: stamp jitter
            return None
        try:
            T_odom_base = self.poses.pose_at(cloud.stamp_s)
        except PoseUnavailable:
            return None
        t0 = time.perf_counter()
        with self._lock:
            T_est = self._T_est
        result, T_new = self._register(cloud, T_odom_base, T_est)
        result = dataclasses.replace(result, duration_s=time.perf_counter() - t0)
        with self._lock:
            self._registrations += 1
            self._last = result
            dt = 0.0 if self._last_stamp_s is None else min(max(cloud.stamp_s - self._last_stamp_s, 0.0), 1.0)
            self._last_stamp_s = cloud.stamp_s
            if T_new is not None and self._T_est is T_est:  # not reset meanwhile
                self._T_est = T_new
                self._accepted += 1
                self._last_good_s = cloud.stamp_s
            shown_xy = (self._T_shown @ T_odom_base).translation()[:2]  # the twin, as the operator sees it
            self._T_shown = self._follow(self._T_shown, self._T_est, shown_xy, dt)
        return result

    def _follow(self, T_shown: vtf.SE3, T_est: vtf.SE3, p_xy: np.ndarray, dt_s: float) -> vtf.SE3:
        """One smoothing step of the shown correction toward the estimate, rate-bounded at the robot."""
        cfg = self.config
        fraction = 1.0 if cfg.smoothing_s == 0 else 1.0 - math.exp(-dt_s / cfg.smoothing_s)
        step = limit(delta_at(T_est, T_shown, p_xy), fraction, cfg.max_rate_mps * dt_s, cfg.max_rate_rps * dt_s)
        return apply_at(step, T_shown, p_xy)

    def _register(
        self, cloud: LiveCloud, T_odom_base: vtf.SE3, T_est: vtf.SE3
    ) -> tuple[Registration, vtf.SE3 | None]:
        cfg, target = self.config, self.target

        def refused(reason: str, fitness=None, information=None, n=0) -> tuple[Registration, None]:
            return Registration(cloud.stamp_s, "lost", reason, fitness, information, n, 0.0), None

        newest = cloud.points_world[cloud.age_frames == 0]  # (N, 3) world, this frame only
        T_odom_world = T_odom_base @ self.T_base_camera @ cloud.T_world_camera.inverse()
        source = prepare_source(transform_points(newest, T_odom_world.as_matrix()), cfg)
        n = source.size()
        if n < cfg.min_points:
            return refused(f"{n} points after thinning (need {cfg.min_points})", n=n)
        source_odom = np.asarray(source.points())[:, :3]
        pivot_xy = (T_est @ T_odom_base).translation()[:2]  # the robot, where the operator looks
        fit = align_planar(
            target, source_odom, np.asarray(source.covs())[:, :3, :3], T_est, pivot_xy,
            cfg.max_correspondence_m, cfg.max_iterations, cfg.min_information, cfg.threads,
        )
        aligned = source_odom @ fit.T_world_odom.rotation().as_matrix().T + fit.T_world_odom.translation()
        _, sq = target.tree.batch_nearest_neighbor_search(aligned, num_threads=cfg.threads)
        fitness = float(np.mean(np.asarray(sq) <= cfg.inlier_m**2))
        info = float(fit.information[0])
        if not fit.converged:
            return refused(f"no convergence in {fit.iterations} iterations ({fit.pairs} pairs)", fitness, info, n)
        if fitness < cfg.min_fitness:
            return refused(f"fitness {fitness:.2f} below {cfg.min_fitness}", fitness, info, n)
        jump = delta_at(fit.T_world_odom, T_est, pivot_xy).distance_m
        if jump > cfg.max_jump_m:
            return refused(f"registration would move the robot {jump:.2f} m", fitness, info, n)
        if fit.held.shape[0]:
            held = ", ".join(f"({v[0]:+.2f}, {v[1]:+.2f}, {v[2]:+.2f})" for v in fit.held)
            reason = f"held along (x, y, yaw) {held}: information {info:.0f} < {cfg.min_information:.0f}"
            return Registration(cloud.stamp_s, "degenerate", reason, fitness, info, n, 0.0), fit.T_world_odom
        return Registration(cloud.stamp_s, "tracking", "", fitness, info, n, 0.0), fit.T_world_odom

    # ------------------------------------------------------------------ latest-wins worker
    def start(self) -> None:
        if self.active and not self._worker.closed:
            self._worker.start()

    def submit(self, cloud: LiveCloud) -> None:
        """Hand a cloud to the worker (returns at once); the newest one waiting wins."""
        if self._worker.started:
            self._worker.submit(cloud)

    def close(self, timeout_s: float = 5.0) -> None:
        self._worker.close(timeout_s)
