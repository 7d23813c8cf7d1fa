"""The whole app config: one YAML file composed of each subsystem's own section model.

```yaml
link:   {type: sim | rosbridge | zenoh | opencr | replay, ...}   # that link's config model
robot:  {camera_mount: {...}, start_pose: {...}}
# or, for several robots in one world (instead of `link:` and `robot:`):
robots: [{name, colour, link: {...}, camera_mount: {...}, start_pose: {...}, teleop_caps: {...}}, ...]
scene:  {path: ..., T_world_scene: {...}}        # or `maze:` to generate the sim maze as splats
fusion: {...}                                    # rf.fusion.FusionConfig
localise: {enabled: true, ...}                   # rf.localise.LocaliseConfig (map → odom)
teleop: {...}                                    # rf.robot.TeleopConfig
viewer: {...}                                    # the viser view (follow camera, point size, ...)
goals:  {radius_m: 0.12, routes: {name: [{x_m, y_m}, ...]}}
server: {host: 127.0.0.1, port: 8000, token: null}
record: {dir: null, on_start: false, ...}          # rf.record.RecordConfig (MCAP sessions)
```

A config with `link:` (and `robot:`) serves one robot named `DEFAULT_ROBOT_NAME` ("burger");
`robots:` lists several, the first being the default robot (the one the single-robot routes
drive). `AppConfig.fleet()` gives each robot's own config either way.

`load_config(path)` reads and validates it; every problem comes back as one `ConfigError` naming
the file and the field. Relative paths are resolved against the config file's folder.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import pathlib
import re
import urllib.parse
from typing import Annotated, Any, Mapping, Union

import pydantic
import viser.transforms as vtf
import yaml
from pydantic import BaseModel, ConfigDict, Field, SecretStr

from rf.frames import Sim3, camera_mount, se2_to_se3
from rf.fusion.config import FusionConfig
from rf.goals import GoalsConfig
from rf.links.opencr import OpencrLinkConfig
from rf.links.replay import ReplayLinkConfig
from rf.links.rosbridge import RosbridgeLinkConfig
from rf.links.zenoh_link import ZenohLinkConfig
from rf.localise.config import LocaliseConfig
from rf.record.config import RecordConfig
from rf.render.cameras import FollowCameraConfig
from rf.robot.config import TeleopConfig
from rf.sim.config import SimLinkConfig
from rf.sim.maze import Pose2D as SimPose2D


class ConfigError(ValueError):
    """The config file is missing, not YAML, or has a field that is wrong (the message says which)."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class CameraMountConfig(_Section):
    """`T_base_camera`: the paper's ZED Mini sits 0.08 m forward and 0.16 m up."""

    forward_m: float = Field(0.08, ge=-2.0, le=2.0)
    left_m: float = Field(0.0, ge=-2.0, le=2.0)
    up_m: float = Field(0.16, ge=-2.0, le=2.0)
    pitch_down_rad: float = Field(0.0, ge=-1.6, le=1.6)

    def T_base_camera(self) -> vtf.SE3:
        return camera_mount(self.forward_m, self.left_m, self.up_m, self.pitch_down_rad)

    @property
    def xyz_m(self) -> tuple[float, float, float]:
        """Where the camera sits on the base (forward, left, up), for drawing it on the twin."""
        return (self.forward_m, self.left_m, self.up_m)


class StartPoseConfig(_Section):
    """`T_world_odom`: where the odometry origin (the robot's start) sits in the world."""

    x_m: float = Field(0.0, ge=-1e4, le=1e4)
    y_m: float = Field(0.0, ge=-1e4, le=1e4)
    yaw_rad: float = Field(0.0, ge=-7.0, le=7.0)

    def T_world_odom(self) -> vtf.SE3:
        return se2_to_se3(self.x_m, self.y_m, self.yaw_rad)


class RobotConfig(_Section):
    camera_mount: CameraMountConfig = CameraMountConfig()
    start_pose: StartPoseConfig = StartPoseConfig()


DEFAULT_ROBOT_NAME = "burger"  # the one robot of a config with `link:`/`robot:` (no `robots:` list)
ROBOT_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")  # a URL path segment as it is: /api/v1/robots/{name}
# Each robot's colour when its entry gives none: the first is the view's own accent (its trail),
# then colours far from it and from each other.
PALETTE = ((230, 120, 30), (40, 150, 230), (60, 190, 90), (200, 70, 200), (230, 200, 40), (230, 60, 60))


def _colour(value: Any) -> tuple[int, int, int]:
    """"#rrggbb" or [r, g, b] (0..255) → (r, g, b); ValueError naming the problem otherwise."""
    if isinstance(value, str):
        if not re.fullmatch(r"#[0-9a-fA-F]{6}", value):
            raise ValueError(f"colour must be '#rrggbb' or [r, g, b], got {value!r}")
        return tuple(int(value[i:i + 2], 16) for i in (1, 3, 5))  # type: ignore[return-value]
    if (isinstance(value, (list, tuple)) and len(value) == 3
            and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value)):
        return tuple(value)  # type: ignore[return-value]
    raise ValueError(f"colour must be '#rrggbb' or [r, g, b] with whole numbers 0..255, got {value!r}")


class TeleopCapsConfig(_Section):
    """One robot's own speed caps, lower than (or equal to) the shared `teleop:` section's."""

    max_linear_mps: float | None = Field(None, gt=0.0)
    max_angular_rps: float | None = Field(None, gt=0.0)


class Sim3Config(_Section):
    scale: float = Field(1.0, gt=0.0)
    rotation_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def to_sim3(self) -> Sim3:
        return Sim3.from_config(self.model_dump())


class MazeSceneConfig(_Section):
    """Generate the simulator's maze as a 3DGS scene (the default when no file is given)."""

    n_gaussians: int = Field(200_000, ge=1_000, le=3_000_000)
    seed: int = 0


class SceneConfig(_Section):
    """The facility's 3DGS model: a file (`path`) registered by `T_world_scene`, or the sim maze."""

    enabled: bool = Field(True, description="false: no splats at all (e.g. a robot in an unscanned place)")
    path: pathlib.Path | None = None
    T_world_scene: Sim3Config = Sim3Config()
    maze: MazeSceneConfig | None = None

    @pydantic.model_validator(mode="after")
    def _one_source(self) -> "SceneConfig":
        if self.path is not None and self.maze is not None:
            raise ValueError("give either scene.path or scene.maze, not both")
        return self


class GamepadMapping(_Section):
    """Axis and button indices for a gamepad whose browser mapping is not the W3C "standard" one.

    A pad the browser maps as "standard" always drives with its left stick (axes 1 and 0) and right
    trigger (button 7, the deadman); any other pad drives only with this mapping configured.
    """

    linear_axis: int = Field(1, ge=0, le=31, description="axis for forward/back")
    angular_axis: int = Field(0, ge=0, le=31, description="axis for turning")
    deadman_button: int = Field(7, ge=0, le=63, description="button held to drive (value > 0.5)")
    invert_linear: bool = Field(True, description="true: pushing forward reads negative, as on most pads")
    invert_angular: bool = Field(True, description="true: pushing left reads negative")


class ViewerConfig(_Section):
    """The viser 3D view hosted by the server."""

    gamepad: GamepadMapping | None = Field(
        None, description="mapping for non-standard gamepads; null: such a pad shows a message and never drives"
    )

    follow: FollowCameraConfig = FollowCameraConfig()
    follow_smoothing_s: float = Field(
        0.15, ge=0.0, le=5.0, description="time constant of the follow camera's exponential smoothing"
    )
    camera_rate_hz: float = Field(30.0, ge=1.0, le=120.0, description="twin and follow-camera updates")
    cloud_rate_hz: float = Field(30.0, ge=1.0, le=120.0, description="most live clouds sent per second")
    max_mbps: float = Field(
        12.0, gt=0.0, le=10_000.0,
        description="most Mbit/s of live cloud to each remote viewer (a 20 Mbit/s link keeps room for "
        "commands; a browser on this machine's loopback has no ceiling); a slower link to a viewer lowers "
        "its own budget, measured from its sends",
    )
    min_cloud_rate_hz: float = Field(
        10.0, ge=0.5, le=120.0,
        description="a viewer short of budget gets fewer points per frame before its frame rate drops below this",
    )
    near_field_m: float = Field(1.5, gt=0.0, le=20.0, description="points this close to the camera are thinned last")
    near_field_points: int = Field(
        12_000, ge=100, le=1_000_000,
        description="points per frame kept before a viewer short of budget gets a lower frame rate instead",
    )
    point_size_m: float = Field(0.012, gt=0.0, le=0.2)
    splat_pack_scale: float = Field(
        100.0,
        ge=1.0,
        le=1e4,
        description="scene scaled up by this before viser packs covariances as float16 (tiny "
        "covariances would round to zero) and the node scaled back down by it",
    )
    scene_preview_gaussians: int = Field(
        80_000, ge=0, le=100_000_000,
        description="a new view first gets the scene in at most this many Gaussians (per voxel the most opaque × "
        "largest, grown for the ones it stands for; 32 B each, 80k is a second of a 20 Mbit/s link), then the "
        "whole scene; 0: the whole scene at once",
    )
    trail_length: int = Field(600, ge=0, le=10_000, description="poses kept in the driven-path trail")
    initial_eye_m: tuple[float, float, float] = Field(
        (-1.7, -1.7, 1.3), description="where a new view's free camera starts (world; inside the scanned room)"
    )
    initial_target_m: tuple[float, float, float] = (0.2, 0.2, 0.0)


class XrConfig(_Section):
    """The headset page (/xr/): how much of a large scene Spark draws a frame (its LoD splat tree)."""

    lod_above_gaussians: int = Field(
        1_000_000, ge=0, le=1_000_000_000,
        description="scenes with more Gaussians than this get Spark's LoD splat tree (built in the page's "
        "worker when it loads) and a per-frame splat budget; smaller ones are drawn whole",
    )
    splat_budget_vr: int = Field(
        500_000, ge=10_000, le=50_000_000,
        description="most splats drawn a frame inside an immersive session (Spark's own default on Quest; "
        "its performance guide recommends at most 1M on Quest 3)",
    )
    splat_budget_flat: int = Field(
        2_500_000, ge=10_000, le=50_000_000, description="most splats drawn a frame on a flat page (desktop)"
    )
    cone_fov0_deg: float = Field(
        70.0, ge=0.0, le=180.0, description="inside VR: full-width cone around the view direction at full detail"
    )
    cone_fov_deg: float = Field(
        120.0, ge=0.0, le=180.0, description="inside VR: the cone at whose edge detail has fallen to cone_foveate"
    )
    cone_foveate: float = Field(0.4, gt=0.0, le=1.0, description="inside VR: detail scale at the cone's edge")
    behind_foveate: float = Field(0.1, gt=0.0, le=1.0, description="inside VR: detail scale behind the viewer")


LinkConfig = Annotated[
    Union[SimLinkConfig, RosbridgeLinkConfig, ZenohLinkConfig, OpencrLinkConfig, ReplayLinkConfig], Field(discriminator="type")
]


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost may resolve anywhere
        return False


class ServerConfig(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_port: int = Field(
        0, ge=0, le=65535,
        description="viser's own port, on loopback only (browsers reach it through /viewer/ws); 0 = any free one",
    )
    token: SecretStr | None = Field(
        None, description="or env RF_TOKEN; required beyond loopback. When set, every route, page and websocket "
                          "needs it except stopping and the e-stop"
    )
    open_viewing: bool = Field(
        False, description="with a token set, let clients without it watch (read-only: GET routes, the live "
                           "points, the 3D view, the telemetry); changing anything still needs the token"
    )
    state_rate_hz: float = Field(10.0, ge=1.0, le=60.0, description="telemetry pushes to each console")
    ws_ping_interval_s: float = Field(
        5.0, gt=0.0, le=60.0,
        description="websocket keepalive: a client that does not answer a ping within ws_ping_timeout_s (one "
                    "that stopped reading, or whose network stalled) is disconnected and its robot stopped",
    )
    ws_ping_timeout_s: float = Field(
        5.0, gt=0.0, le=120.0,
        description="how long a ping may go unanswered; extended while the ping is still queued behind data "
                    "the client is taking (a 3D view loading its scene over a slow link; server.ws_protocol)",
    )
    render_max_pixels: int = Field(
        1920 * 1080, ge=16 * 16, le=4096 * 4096, description="largest GET /render image, width × height"
    )
    render_max_concurrent: int = Field(
        2, ge=1, le=16, description="renders in flight at once; one more is answered 429 with Retry-After"
    )
    render_timeout_s: float = Field(20.0, gt=0.0, le=600.0, description="a render slower than this is 503")
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="host names (or '*.suffix') the server answers to besides loopback, IP literals and this "
                    "machine's name; any other Host header is refused (DNS rebinding)",
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="browser origins besides the server's own that may drive or change state, e.g. "
                    "'https://ops.example.org'",
    )

    @pydantic.field_validator("allowed_origins")
    @classmethod
    def _origins_are_origins(cls, origins: list[str]) -> list[str]:
        for origin in origins:
            parts = urllib.parse.urlsplit(origin)
            if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/"):
                raise ValueError(f"{origin!r} is not an origin (scheme://host[:port], http or https)")
        return origins

    @property
    def loopback(self) -> bool:
        return _is_loopback(self.host)

    def resolved_token(self) -> str | None:
        """The config token, else `RF_TOKEN` from the environment, else None."""
        if self.token is not None and self.token.get_secret_value():
            return self.token.get_secret_value()
        return os.environ.get("RF_TOKEN") or None


class RobotEntryConfig(_Section):
    """One robot of a `robots:` list: its own link, mount, start pose, colour and caps."""

    name: str = Field(description="unique, URL-safe (a-z, 0-9, '-', '_'; up to 32): /api/v1/robots/{name}")
    colour: tuple[int, int, int] | None = Field(
        None, description="its twin's and live points' colour: '#rrggbb' or [r, g, b]; null: the next of the palette")
    link: LinkConfig
    camera_mount: CameraMountConfig = CameraMountConfig()
    start_pose: StartPoseConfig = StartPoseConfig()
    teleop_caps: TeleopCapsConfig = TeleopCapsConfig()

    @pydantic.field_validator("name")
    @classmethod
    def _url_safe(cls, name: str) -> str:
        if not ROBOT_NAME.fullmatch(name):
            raise ValueError(f"robot name {name!r} must be 1-32 of a-z, 0-9, '-', '_' (starting with a letter or digit)")
        return name

    @pydantic.field_validator("colour", mode="before")
    @classmethod
    def _colour(cls, value: Any) -> Any:
        return None if value is None else _colour(value)


@dataclasses.dataclass(frozen=True)
class FleetMember:
    """One served robot: its name, colour and the app config as that robot sees it (its own
    `link`, `robot` and `teleop`; every other section shared)."""

    name: str
    colour: tuple[int, int, int]
    config: "AppConfig"


class AppConfig(_Section):
    _base_dir: pathlib.Path = pydantic.PrivateAttr(default_factory=pathlib.Path.cwd)

    # With `robots:` these two are the first robot's (filled in by `_one_or_many`).
    link: LinkConfig = Field(None, validate_default=False)  # type: ignore[assignment]
    robot: RobotConfig = RobotConfig()
    robots: list[RobotEntryConfig] | None = Field(
        None, min_length=1, max_length=16,
        description="several robots in one world (instead of link: and robot:); the first is the default robot")
    scene: SceneConfig = SceneConfig()
    fusion: FusionConfig = FusionConfig()
    localise: LocaliseConfig = LocaliseConfig()
    teleop: TeleopConfig = TeleopConfig()
    viewer: ViewerConfig = ViewerConfig()
    xr: XrConfig = XrConfig()
    goals: GoalsConfig = GoalsConfig()
    server: ServerConfig = ServerConfig()
    record: RecordConfig = RecordConfig()

    @pydantic.model_validator(mode="before")
    @classmethod
    def _link_or_robots(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and data.get("robots") is not None:
            both = [k for k in ("link", "robot") if k in data]
            if both:
                raise ValueError(f"give either robots: or {' and '.join(both)}: (one robot), not both")
        elif isinstance(data, Mapping) and "link" not in data:
            raise ValueError("link: is required (or robots:, a list of robots each with its link)")
        return data

    @pydantic.model_validator(mode="after")
    def _one_or_many(self) -> "AppConfig":
        if self.robots is None:
            return self
        names = [r.name for r in self.robots]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"robot names must be unique: {', '.join(repeated)} appear more than once")
        first = self.robots[0]
        self.link, self.robot = first.link, RobotConfig(camera_mount=first.camera_mount, start_pose=first.start_pose)
        for entry in self.robots:
            caps = entry.teleop_caps
            for field, cap in (("max_linear_mps", caps.max_linear_mps), ("max_angular_rps", caps.max_angular_rps)):
                if cap is not None and cap > getattr(self.teleop, field):
                    raise ValueError(f"robot {entry.name!r}: teleop_caps.{field} {cap} is above teleop.{field} "
                                     f"{getattr(self.teleop, field)}")
        return self

    def fleet(self) -> list[FleetMember]:
        """Every served robot, the default first: one named `DEFAULT_ROBOT_NAME` without `robots:`."""
        if self.robots is None:
            return [FleetMember(DEFAULT_ROBOT_NAME, PALETTE[0], self)]
        members = []
        for i, entry in enumerate(self.robots):
            caps = {k: v for k, v in entry.teleop_caps.model_dump().items() if v is not None}
            link = entry.link
            if link.type == "sim" and link.start_pose is None and "start_pose" in entry.model_fields_set:
                # A simulated robot starts where its entry says odom's origin is (not its route's start).
                pose = entry.start_pose
                link = link.model_copy(update={"start_pose": SimPose2D(x_m=pose.x_m, y_m=pose.y_m, yaw_rad=pose.yaw_rad)})
            config = self.model_copy(update={
                "link": link,
                "robot": RobotConfig(camera_mount=entry.camera_mount, start_pose=entry.start_pose),
                "teleop": self.teleop.model_copy(update=caps),  # checked against the shared caps above
            })
            config._base_dir = self._base_dir
            members.append(FleetMember(entry.name, entry.colour or PALETTE[i % len(PALETTE)], config))
        return members

    @property
    def base_dir(self) -> pathlib.Path:
        """The config file's folder: relative paths in any section resolve against it."""
        return self._base_dir


def _deep_merge(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _describe(error: pydantic.ValidationError) -> str:
    lines = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        lines.append(f"  {where}: {item['msg']}")
    return "\n".join(lines)


def parse_config(
    data: Mapping[str, Any], base_dir: pathlib.Path, source: str = "config"
) -> AppConfig:
    """Validate a config mapping; relative paths are taken relative to `base_dir`."""
    try:
        config = AppConfig.model_validate(data)
    except pydantic.ValidationError as exc:
        raise ConfigError(f"{source} is not valid:\n{_describe(exc)}") from None
    config._base_dir = base_dir.resolve()
    if config.scene.path is not None and not config.scene.path.is_absolute():
        config.scene.path = (base_dir / config.scene.path).resolve()
    if config.link.type == "zenoh" and config.link.tls is not None:
        config.link.tls = config.link.tls.resolved(base_dir)
    return config


def load_config(path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> AppConfig:
    """Read `path` (YAML), deep-merge `overrides` over it, validate, resolve relative paths."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping of sections, not {type(data).__name__}")
    if overrides:
        data = _deep_merge(data, overrides)
    return parse_config(data, path.resolve().parent, source=str(path))


__all__ = [
    "AppConfig",
    "CameraMountConfig",
    "ConfigError",
    "DEFAULT_ROBOT_NAME",
    "FleetMember",
    "GamepadMapping",
    "LinkConfig",
    "MazeSceneConfig",
    "RobotConfig",
    "RobotEntryConfig",
    "SceneConfig",
    "ServerConfig",
    "StartPoseConfig",
    "ViewerConfig",
    "load_config",
    "parse_config",
]
