"""The telemetry snapshot (GET /api/v1/state and the websocket state stream)."""

from __future__ import annotations

import dataclasses
import time

from server.localise_state import localise_status, truth_pose
from server.models import EStopPress, FrameStats, GoalEvent, Pose2D, State, StudyState, UplinkTelemetry
from server.runtime import Runtime


def build_state(runtime: Runtime) -> State:
    now_s = runtime.link_now_s()  # ages are of capture stamps: the link's clock
    arbiter = runtime.arbiter.state()
    link_status = runtime.link.status
    shown = runtime.shown_pose_sample()  # the shown pose and the truth for one link-clock stamp
    latest = runtime.poses.latest()
    battery = runtime.battery
    cloud = runtime.frames.last
    stats = runtime.fusion.stats
    viewer = runtime.viewer
    uplink = runtime.link.uplink()
    study = runtime.study.telemetry() if runtime.study is not None else None
    recording = runtime.recording.status() or {}
    return State(
        stamp_s=time.time(),
        link_stamp_s=now_s,
        link_lag_s=runtime.link_lag_s(),
        link_lag_bound_s=runtime.config.teleop.watchdog_s,
        pose_world=Pose2D.of(shown[1] if shown is not None else None),
        odom_pose_world=Pose2D.of(runtime.raw_pose_now()),
        pose_stamp_s=shown[0] if shown is not None else None,
        truth_pose_world=truth_pose(runtime, shown[0] if shown is not None else None),
        localise=localise_status(runtime, now_s),
        linear_mps=latest.linear_mps if latest else None,
        angular_rps=latest.angular_rps if latest else None,
        commanded_linear_mps=arbiter.command.linear_mps,
        commanded_angular_rps=arbiter.command.angular_rps,
        command_reason=arbiter.reason,
        link_state=link_status.state.value,
        link_detail=link_status.detail,
        link_reconnects=link_status.reconnects,
        battery_v=battery.voltage_v if battery else None,
        battery_percentage=battery.percentage if battery else None,
        lease_holder=arbiter.lease_holder,
        estop=arbiter.estop,
        estop_reason=arbiter.estop_reason,
        estop_latches=[EStopPress(reason=p.reason, sender=p.sender, stamp_s=p.stamp_s) for p in arbiter.estop_latches],
        estop_presses=arbiter.estop_presses,
        needs_release=arbiter.needs_release,
        max_linear_mps=arbiter.max_linear_mps,
        max_angular_rps=arbiter.max_angular_rps,
        frames=FrameStats(
            frames_fused=stats.fused,
            frames_dropped=sum(stats.dropped.values()),
            rate_hz=runtime.frames.rate_hz(),
            age_s=(now_s - cloud.stamp_s) if cloud else None,
            points=len(cloud) if cloud else None,
            new_points=int(cloud.new_mask.sum()) if cloud is not None and cloud.new_mask is not None else None,
            processing_ms=cloud.processing_s * 1e3 if cloud else None,
        ),
        uplink=UplinkTelemetry(**dataclasses.asdict(uplink)) if uplink is not None else None,
        viewers=len(viewer.clients()) if viewer else 0,
        layers=viewer.layers if viewer else {},
        point_size_m=viewer.point_size_m if viewer else runtime.config.viewer.point_size_m,
        recording_dropped=recording.get("dropped", {}),
        recording_error=recording.get("error"),
        camera_lock=runtime.study.camera_lock if runtime.study is not None else None,
        study=StudyState(**study) if study is not None else None,
        link_events=[GoalEvent.of(e) for e in list(runtime.events)[-10:]],
    )


class SharedState:
    """The websocket stream's snapshot, built once per telemetry tick and shared by every console.

    Each console's stream runs at `server.state_rate_hz` on its own phase; a snapshot younger than
    half a period is reused, so N watching consoles cost one `build_state` per tick, not N.
    Used from the event loop only (no lock needed).
    """

    def __init__(self, runtime: Runtime, fleet=None) -> None:
        """`fleet` (a `server.fleet.Fleet` of several robots): each snapshot also lists every robot
        (`robots`: name, colour, pose, link state, lease holder), so a console sees them all."""
        self._runtime = runtime
        self._fleet = fleet if fleet is not None and len(fleet) > 1 else None
        self._max_age_s = 0.5 / runtime.config.server.state_rate_hz
        self._built_s = -float("inf")
        self._dump: dict = {}

    def latest(self) -> dict:
        """The shared snapshot as a JSON-ready dict; callers copy it before adding their own keys."""
        now_s = time.perf_counter()
        if now_s - self._built_s >= self._max_age_s:
            self._dump = build_state(self._runtime).model_dump(mode="json")  # NaN → null, as GET /state
            self._dump["robot"] = self._runtime.name
            if self._fleet is not None:
                from server.routes.robots import summaries  # the routes import this module

                self._dump["robots"] = [s.model_dump(mode="json") for s in summaries(self._fleet)]
            self._built_s = now_s
        return self._dump
