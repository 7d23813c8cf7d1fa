"""The localiser measured in the simulator: a route driven by the scripted driver, off vs on.

`run_route` steps a `SimWorld` by hand (deterministic, faster than real time), feeds odometry to a
`PoseBuffer`, fuses every camera frame with the pose the localiser gives (or the fixed start pose
with localisation off) and registers it, then compares with the simulator's ground truth:

- pose error: the twin's pose (`T_world_odom · T_odom_base`) against the true `T_world_base`;
- point error: distance of the fused live points to the true surfaces (maze and extra boxes);
- change highlighting: precision and recall of "new" points against the points on extra boxes,
  and the share of points on the unchanged maze wrongly marked new.

Used by tests/test_localise_sim.py (short runs, bounds) and bench/bench_localise.py (whole routes).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Iterator

import numpy as np

from rf.frames import camera_mount, yaw_of
from rf.fusion import FusionConfig, FusionPipeline, LiveCloud, PoseBuffer
from rf.fusion.errors import FrameDropped
from rf.links.base import RgbdFrame
from rf.links.diff_drive_odometry import wrap_angle
from rf.localise.changes import ChangeMarker
from rf.localise.config import LocaliseConfig
from rf.localise.localiser import Localiser
from rf.localise.target import RegistrationTarget
from rf.sim.config import SimLinkConfig
from rf.sim.driver import goal_command
from rf.sim.world import SimWorld

MOUNT = camera_mount(0.08, 0.0, 0.16)  # the paper's ZED Mini mount (configs/sim_maze.yaml)

# The drift: odometry that reads 5 % long, turns 3 % too far and has a gyro bias, with noise.
DRIFT = {
    "linear_scale_error": 0.05,
    "angular_scale_error": 0.03,
    "yaw_drift_rps": 0.002,
    "linear_noise_m_per_sqrt_m": 0.005,
    "angular_noise_rad_per_sqrt_rad": 0.005,
}


@dataclasses.dataclass
class RouteResult:
    """Per-frame figures of one run (arrays over registered frames)."""

    localise: bool
    sim_s: float
    frames: int
    goals_reached: int
    goals_total: int
    pose_error_m: np.ndarray  # (F,) twin position error
    yaw_error_rad: np.ndarray  # (F,) twin heading error, absolute
    point_error_m: np.ndarray  # (F,) median distance of the frame's points to the true surfaces
    registration_s: np.ndarray  # (R,) wall time per registration
    statuses: dict[str, int]
    change_tp: int = 0
    change_fp: int = 0
    change_fn: int = 0
    unchanged_points: int = 0

    def summary(self) -> dict:
        def stats(a: np.ndarray, scale: float) -> dict:
            if a.size == 0:
                return {}
            return {"median": float(np.median(a)) * scale, "p95": float(np.percentile(a, 95)) * scale, "max": float(a.max()) * scale}

        out = {
            "localise": self.localise,
            "sim_s": self.sim_s,
            "frames": self.frames,
            "goals_reached": f"{self.goals_reached}/{self.goals_total}",
            "pose_error_cm": stats(self.pose_error_m, 100),
            "yaw_error_deg": stats(self.yaw_error_rad, 180 / math.pi),
            "point_error_cm": stats(self.point_error_m, 100),
            "registration_ms": stats(self.registration_s, 1e3),
            "statuses": self.statuses,
        }
        if self.change_tp + self.change_fn:
            out["changes"] = {
                "recall": self.change_tp / (self.change_tp + self.change_fn),
                "precision": self.change_tp / max(self.change_tp + self.change_fp, 1),
                "false_positive_share": self.change_fp / max(self.unchanged_points, 1),
            }
        return out


def fused_frames(
    world: SimWorld, poses: PoseBuffer, pipeline: FusionPipeline, until_s: float,
    before_step: Callable[[SimWorld], bool] | None = None,
) -> Iterator[tuple[RgbdFrame, LiveCloud]]:
    """Step `world` at its physics rate until `until_s` (or `before_step` says False), feeding its
    odometry to `poses`; yield each camera frame with its fused cloud (frames without a pose skipped)."""
    dt = 1.0 / world.config.physics_hz
    while world.sim_time_s < until_s:
        if before_step is not None and not before_step(world):
            return
        for item in world.step(dt):
            if item.topic == "odometry":
                poses.add(item.message)
            elif item.topic == "rgbd":
                try:
                    cloud = pipeline.fuse(item.message)
                except FrameDropped:
                    continue
                yield item.message, cloud


def run_route(
    sim: SimLinkConfig,
    target: RegistrationTarget,
    localise: LocaliseConfig,
    max_sim_s: float = 400.0,
    linear_mps: float = 0.05,
    angular_rps: float = 0.5,
    fusion: FusionConfig = FusionConfig(voxel_size_m=0.01, max_points=60_000),
    measure_changes: bool = False,
    settle_s: float = 2.0,
) -> RouteResult:
    """Drive `sim`'s route at the given speed caps (the study's by default) until its last goal or `max_sim_s`."""
    world = SimWorld(sim, MOUNT)
    poses = PoseBuffer(fusion.pose_buffer_s, fusion.pose_max_gap_s)
    localiser = Localiser(localise, target, world.T_world_odom, MOUNT, poses)
    pipeline = FusionPipeline(fusion, MOUNT, localiser.T_world_odom, poses)
    marker = ChangeMarker(target, localise.changes) if measure_changes else None
    pose_err, yaw_err, point_err, reg_s = [], [], [], []
    statuses: dict[str, int] = {}
    tp = fp = fn = unchanged = 0
    done_s: list[float] = []

    def drive(world: SimWorld) -> bool:
        if not done_s and world.goal_index >= len(world.goals):
            done_s.append(world.sim_time_s)
        world.command(*goal_command(world, linear_mps, angular_rps))
        return not done_s or world.sim_time_s <= done_s[0] + settle_s

    for frame, cloud in fused_frames(world, poses, pipeline, max_sim_s, drive):
        T_truth = world.true_pose()
        T_twin = localiser.T_world_odom() @ poses.pose_at(frame.stamp_s)
        pose_err.append(float(np.linalg.norm((T_twin.translation() - T_truth.translation())[:2])))
        yaw_err.append(abs(wrap_angle(yaw_of(T_twin) - yaw_of(T_truth))))
        if len(cloud):
            sample = cloud.points_world[:: max(1, len(cloud) // 2000)]
            point_err.append(float(np.median(world.geometry.distance_to_surfaces(sample))))
        t0 = time.perf_counter()
        result = localiser.process(cloud)
        if result is not None:
            reg_s.append(time.perf_counter() - t0)
            statuses[result.status] = statuses.get(result.status, 0) + 1
        if marker is not None and len(cloud):
            new = marker.new_mask(cloud.points_world)
            truth = world.on_extra_box(cloud.points_world)
            tp += int(np.count_nonzero(new & truth))
            fp += int(np.count_nonzero(new & ~truth))
            fn += int(np.count_nonzero(~new & truth))
            unchanged += int(np.count_nonzero(~truth))
    return RouteResult(
        localise=localise.enabled,
        sim_s=world.sim_time_s,
        frames=len(pose_err),
        goals_reached=world.goal_index,
        goals_total=len(world.goals),
        pose_error_m=np.array(pose_err),
        yaw_error_rad=np.array(yaw_err),
        point_error_m=np.array(point_err),
        registration_s=np.array(reg_s),
        statuses=statuses,
        change_tp=tp,
        change_fp=fp,
        change_fn=fn,
        unchanged_points=unchanged,
    )
