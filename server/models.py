"""Typed request and response bodies of the control API (OpenAPI at /docs).

Requests forbid unknown fields and refuse NaN and infinities: a malformed request is a 422 with a
message and changes nothing. Limits that depend on the config (speed caps, command lifetime) are
checked by the arbiter and answered 422 the same way — never clamped into motion.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

import viser.transforms as vtf

from rf.frames import yaw_of
from rf.links.base import LinkEvent


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class DriveRequest(_Request):
    lease_id: str = Field(min_length=1, max_length=64)
    linear_mps: float = Field(description="forward speed, m/s (+ forward); within the cap")
    angular_rps: float = Field(description="yaw rate, rad/s (+ counter-clockwise); within the cap")
    lifetime_s: float = Field(0.3, gt=0.0, description="how long the command holds; at most the config's cap")


class LeaseAcquireRequest(_Request):
    holder: str = Field("operator", min_length=1, max_length=64, pattern=r"^[\w .@:-]+$")


class LeaseReleaseRequest(_Request):
    lease_id: str = Field(min_length=1, max_length=64)


class LeaseResponse(BaseModel):
    lease_id: str
    holder: str
    timeout_s: float


class EStopRequest(_Request):
    reason: str = Field("operator", max_length=200)
    lease_id: str | None = Field(None, max_length=64, description="the driver's lease id: a study counts its e-stops")


class EStopResetRequest(_Request):
    lease_id: str | None = Field(
        None, min_length=1, max_length=64,
        description="the drive lease's id (from lease/acquire): required while a lease is held, so that only "
        "the driver resets",
    )


class CapsRequest(_Request):
    max_linear_mps: float = Field(ge=0.0)
    max_angular_rps: float = Field(ge=0.0)


ConsoleTag = Annotated[str, Field(
    min_length=8, max_length=64, pattern=r"^[A-Za-z0-9_-]+$",
    description="the random tag the console page gave its 3D view",
)]


class CameraModeRequest(_Request):
    mode: Literal["follow", "free"]
    console_tag: ConsoleTag
    robot: str | None = Field(None, max_length=32, description="the robot a follow camera follows (GET "
                              "/api/v1/robots); null: the default robot")


class XrModeRequest(_Request):
    mode: Literal["follow", "free"] = Field(description="follow: egocentric; free: exocentric")


class StreamBudgetRequest(_Request):
    console_tag: ConsoleTag
    max_mbps: float | None = Field(
        gt=0.0, le=10_000.0,
        description="this console's own ceiling for its live view, Mbit/s (the configured viewer.max_mbps "
        "still holds above it); null: the configured one",
    )


class SplatDetailRequest(_Request):
    console_tag: ConsoleTag
    detail: Literal["whole", "preview"] = Field(
        description="whole: every splat of the scene; preview: only the preview's fewer, larger splats, "
        "which a slow link carries in a second or two",
    )


class StreamReport(BaseModel):
    """What one 3D view gets of the live cloud (`rf.fusion.view_budget.BudgetReport`)."""

    ceiling_mbps: float | None = Field(description="the configured viewer.max_mbps; null for a view on the server's loopback")
    override_mbps: float | None = Field(description="this console's own ceiling, if it set one")
    link_mbps: float | None = Field(description="the link rate its sends measured; null while the link has room")
    budget_mbps: float | None = Field(description="what the live cloud may use now, the smallest of the three; null: unlimited")
    delivered_mbps: float = Field(description="bytes handed to its network over the last 2 s")
    rate_hz: float = Field(description="clouds sent to it over the last 2 s")
    points_per_frame: int | None
    far_voxel_m: float | None = Field(description="the far field's voxel in the last cloud; null: not thinned")
    scene_gaussians: int = Field(description="splats this view has confirmed: the preview's until the whole scene arrives")
    scene_total_gaussians: int = Field(description="splats in the scene")
    splat_detail: Literal["whole", "preview"] = Field(description="what this view is to show (PUT view/splats)")


class StreamResponse(BaseModel):
    views: list[StreamReport] = Field(description="one per 3D view with this console tag (usually one)")


class ViewRequest(_Request):
    layers: dict[Literal["splats", "live", "changes", "twin", "goals", "trail", "grid"], bool] = Field(default_factory=dict)
    point_size_m: float | None = Field(None, gt=0.0, le=0.2)


class GoalSelectRequest(_Request):
    route: str | None = Field(description="a route name from GET goals, or null to clear")


class Pose2D(BaseModel):
    x_m: float
    y_m: float
    yaw_rad: float

    @classmethod
    def of(cls, T: vtf.SE3 | None) -> "Pose2D | None":
        """The planar pose (x, y, yaw about +z) of `T`, or None."""
        if T is None:
            return None
        x, y = T.translation()[:2]
        return cls(x_m=float(x), y_m=float(y), yaw_rad=yaw_of(T))


class LocaliseStatus(BaseModel):
    """The localiser (rf.localise): REP-105's map → odom correction and whether to trust it."""

    status: Literal["tracking", "degenerate", "lost", "off"] = Field(
        description="tracking: corrected; degenerate: held along a direction the view does not "
        "constrain (a blank wall); lost: registrations refused, the last good correction kept; off"
    )
    reason: str
    T_world_odom: Pose2D = Field(description="the correction in use: where odom's origin sits in the world")
    correction_m: float | None = Field(description="corrected minus odometry-only robot position, metres")
    correction_rad: float | None = Field(description="corrected minus odometry-only heading, radians")
    fitness: float | None = Field(description="share of the last registration's points on the map (0..1)")
    information_min: float | None = Field(description="smallest horizontal translation information, 1/m²")
    last_good_age_s: float | None = Field(description="now − capture time of the last accepted registration")
    registration_ms: float | None
    registrations: int
    accepted: int


class FrameStats(BaseModel):
    frames_fused: int
    frames_dropped: int
    rate_hz: float | None
    age_s: float | None = Field(description="now − capture time of the newest live cloud")
    points: int | None
    new_points: int | None = Field(description="points of the newest cloud the splat map does not explain")
    processing_ms: float | None


class UplinkTelemetry(BaseModel):
    """The robot → server camera stream, measured by the link over its last 2 s."""

    transport: str = Field(description="how depth (and colour) arrive, e.g. 'compressedDepth rvl (16UC1) + jpeg colour'")
    mbps: float | None = Field(description="everything the link received, Mbit/s")
    frame_rate_hz: float | None = Field(description="depth frames received a second")
    frame_age_ms: float | None = Field(description="median age of a depth frame on arrival (capture → received)")
    decode_ms: float | None = Field(description="server CPU decoding a frame (depth and its colour)")
    throttle_ms: int | None = Field(description="camera spacing asked of the robot now (rosbridge throttle_rate; back-pressure raises it)")


class GoalEvent(BaseModel):
    """A `LinkEvent` as the API shows it (goal progress and the link's own events alike)."""

    stamp_s: float
    kind: str
    message: str

    @classmethod
    def of(cls, event: LinkEvent) -> "GoalEvent":
        return cls(stamp_s=event.stamp_s, kind=event.kind, message=event.message)


class EStopPress(BaseModel):
    """One press of the latched e-stop, with its sender."""

    reason: str
    sender: str = Field(description="who pressed it: transport and address, e.g. 'rest 127.0.0.1:51200'")
    stamp_s: float


class StudyState(BaseModel):
    """The study as the telemetry shows it (the console and the XR page's HUD line)."""

    study: str
    participant: int | None
    condition: str | None
    phase: str = Field(description="idle | preparing (the robot being put at the start) | ready | running | done")
    route: str | None
    goal_index: int | None = Field(description="0-based index of the goal to reach next while running")
    goals_total: int | None
    trial_id: str | None
    practice: bool
    lock_reason: str | None = Field(description="why layers, caps, camera and route cannot change now")


class State(BaseModel):
    stamp_s: float = Field(description="the server's wall clock when this was made")
    link_stamp_s: float = Field(description="the same moment in the link's clock (the robot's; the simulator's "
                                "when simulated), which capture stamps and ages use")
    link_lag_s: float | None = Field(None, description="how far the simulator runs behind the wall clock "
                                     "(it catches up; non-zero only while the machine cannot keep up); null: not a simulator")
    link_lag_bound_s: float = Field(description="above this lag the console warns: the teleop watchdog period, an "
                                    "input's validity (the simulated robot answers later than an input stays valid)")
    pose_world: Pose2D | None = Field(description="the pose the operator sees: odometry placed by the localiser's correction")
    odom_pose_world: Pose2D | None = Field(description="odometry alone: the configured start pose × odometry")
    pose_stamp_s: float | None = Field(None, description="the link-clock time pose_world and truth_pose_world are "
                                       "for (the odometry's: now, or its newest sample when now is past it)")
    truth_pose_world: Pose2D | None = Field(description="the simulator's ground truth at pose_stamp_s (sim link only)")
    localise: LocaliseStatus
    linear_mps: float | None = Field(description="measured (odometry)")
    angular_rps: float | None
    commanded_linear_mps: float
    commanded_angular_rps: float
    command_reason: str
    link_state: str
    link_detail: str
    link_reconnects: int
    battery_v: float | None
    battery_percentage: float | None
    lease_holder: str | None
    estop: bool
    estop_reason: str = Field(description="the reason of the press that latched it (later presses do not overwrite it)")
    estop_latches: list[EStopPress] = Field(
        description="every press of the e-stop since it latched, first first (at most 16 kept)")
    estop_presses: int = Field(description="presses since it latched, kept or not")
    needs_release: bool = Field(
        description="the e-stop was reset: joystick input drives only after a released deadman or centred stick")
    max_linear_mps: float
    max_angular_rps: float
    frames: FrameStats
    uplink: UplinkTelemetry | None = Field(description="the camera stream from the robot; null when the link measures none")
    viewers: int
    layers: dict[str, bool]
    point_size_m: float
    recording_dropped: dict[str, int] = Field(
        default_factory=dict, description="frames the running recording dropped per channel (its writer behind)")
    recording_error: str | None = Field(None, description="why the running recording stopped writing")
    camera_lock: Literal["follow", "free"] | None = Field(
        None, description="the camera mode a study condition fixes for every view (XR: follow = egocentric, "
        "free = exocentric); null: free to choose")
    study: StudyState | None = Field(None, description="the study trial ready or running; null without a study")
    link_events: list[GoalEvent] = Field(
        description="the link's latest events, oldest first: collisions, command timeouts, the simulator's goal times"
    )


class GoalsResponse(BaseModel):
    routes: dict[str, list[tuple[float, float]]]
    active_route: str | None
    next_index: int | None
    reached: int
    started_s: float | None
    finished_s: float | None
    events: list[GoalEvent]


class ErrorBody(BaseModel):
    """Every refusal (401, 403, 404, 409, 415, 429, 503): what was wrong, in one sentence."""

    detail: str


class ValidationProblem(BaseModel):
    loc: list[str | int] = Field(description="where: 'body', 'query' or 'path', then the field")
    msg: str
    type: str


class ValidationErrorBody(BaseModel):
    """A malformed request (422): one summary line and each bad field. The offending values are
    left out (a NaN is not even valid JSON)."""

    detail: str
    errors: list[ValidationProblem] = Field(
        default_factory=list, description="per field, when the request did not match its schema")


class Ok(BaseModel):
    ok: bool = True
    detail: str = ""


class JoystickMessage(_Request):
    """One joystick sample on /api/v1/teleop (up to 60 Hz)."""

    type: Literal["joy"]
    seq: int = Field(ge=0, le=2**53 - 1, description="echoed in the ack; at most 2^53 - 1 (exact in JavaScript)")
    client_time_ms: float
    linear: float = Field(ge=-1.0, le=1.0, description="forward axis, +1 full forward")
    angular: float = Field(ge=-1.0, le=1.0, description="turn axis, +1 full counter-clockwise (left)")
    deadman: bool


class AcquireMessage(_Request):
    type: Literal["acquire"]
    holder: str = Field("console", min_length=1, max_length=64, pattern=r"^[\w .@:-]+$")


class SimpleMessage(_Request):
    type: Literal["release", "ping", "estop_reset"]  # stop and estop are acted on before any validation
    seq: int | None = Field(None, ge=0, le=2**53 - 1)
    client_time_ms: float | None = None
