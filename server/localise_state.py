"""The localiser's part of the state snapshot: its status, and the three poses to compare."""

from __future__ import annotations

import math

from rf.frames import yaw_of
from rf.links.diff_drive_odometry import wrap_angle
from server.models import LocaliseStatus, Pose2D
from server.runtime import Runtime


def localise_status(runtime: Runtime, now_s: float) -> LocaliseStatus:
    state = runtime.localiser.state()
    corrected, raw = runtime.pose_now(), runtime.raw_pose_now()
    correction_m = correction_rad = None
    if corrected is not None and raw is not None:
        correction_m = float(math.hypot(*(corrected.translation() - raw.translation())[:2]))
        correction_rad = wrap_angle(yaw_of(corrected) - yaw_of(raw))
    return LocaliseStatus(
        status=state.status,
        reason=state.reason,
        T_world_odom=Pose2D.of(state.T_world_odom),
        correction_m=correction_m,
        correction_rad=correction_rad,
        fitness=state.fitness,
        information_min=state.information_min,
        last_good_age_s=now_s - state.last_good_stamp_s if state.last_good_stamp_s is not None else None,
        registration_ms=state.last_duration_s * 1e3 if state.last_duration_s is not None else None,
        registrations=state.registrations,
        accepted=state.accepted,
    )


def truth_pose(runtime: Runtime, stamp_s: float | None = None) -> Pose2D | None:
    """Ground truth `T_world_base` where the link knows it (the simulator): at `stamp_s` (the
    shown pose's link-clock time) while the link still has it, else now."""
    truth = runtime.true_pose_at(stamp_s) if stamp_s is not None else None
    if truth is None:
        true_pose = getattr(runtime.link, "true_pose", None)
        truth = true_pose() if true_pose is not None else None
    return Pose2D.of(truth)
