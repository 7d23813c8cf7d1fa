"""`SimLinkConfig`: the `link:` section of the app config when `type: sim`."""

from __future__ import annotations

import math
import pathlib
from typing import Literal

import pydantic

from rf.camera import PinholeCamera
from rf import config_files
from rf.fusion.stereo import ZED_MINI_BASELINE_M, StereoMatcherConfig
from rf.sim.maze import Pose2D, SimConfigError
from rf.sim.robot import BurgerParams
from rf.sim.transport import SimTransport


class _Model(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)


class OdometryModel(_Model):
    """Wheel/IMU odometry errors. All zero: odometry equals ground truth (in the odom frame)."""

    rate_hz: float = pydantic.Field(50.0, gt=0)
    latency_s: float = pydantic.Field(0.0, ge=0, description="delivery delay; the stamp stays the capture time")
    linear_noise_m_per_sqrt_m: float = pydantic.Field(0.0, ge=0, description="random walk on travelled distance")
    angular_noise_rad_per_sqrt_rad: float = pydantic.Field(0.0, ge=0, description="random walk on turned angle")
    linear_scale_error: float = pydantic.Field(0.0, gt=-0.5, lt=0.5, description="e.g. 0.02: wheels read 2 % long")
    angular_scale_error: float = pydantic.Field(0.0, gt=-0.5, lt=0.5)
    yaw_drift_rps: float = pydantic.Field(0.0, description="gyro bias, rad/s, accumulates even at rest")


class SimStereoConfig(_Model):
    """The paper's stereo stream (`link.transport: stereo`): the robot sends a rectified pair as
    JPEG, the operator's side matches it (`rf.fusion.stereo`)."""

    baseline_m: float = pydantic.Field(ZED_MINI_BASELINE_M, gt=0, le=1.0, description="right camera at +x of the left (ZED Mini: 63 mm)")
    jpeg_quality: int = pydantic.Field(90, ge=1, le=100, description="of both images, as image_transport's compressed would send them")
    grain_amp: float = pydantic.Field(
        0.2, ge=0, le=0.5,
        description="brightness grain (±amp, 1 cm and 4 cm cells) the stereo camera sees on every surface when the "
        "maze's texture has none: the fine detail real surfaces have and matching needs (the splats keep the maze's "
        "texture; it costs the renderer ~1.5-2x)",
    )  # fmt: skip
    # A camera pixel integrates the light over its width; one ray a pixel, the maze's sharp texture
    # aliases and the sub-pixel disparity (along the rows: 2 cm at 2 m is 0.11 px at 640 x 360) is
    # lost (bench/bench_stereo.py). Costs the renderer this many times.
    supersample: int = pydantic.Field(4, ge=1, le=8, description="rays across each pixel along its row, averaged")
    matcher: StereoMatcherConfig = StereoMatcherConfig()


class SimCameraConfig(_Model):
    """The ZED Mini–like RGB-D camera. Depth is float32 metres (0 = no reading), colour RGB uint8.

    On one core of the 2-core dev machine (bench/bench_sim.py, results/sim.json, a quiet run; more
    under load) a level camera's 1280 x 720 frame costs 3.8 ms (SimLink at 30 Hz: 29% of a core)
    and a 640 x 360 frame 1.0 ms (10%); a pitched or rolled mount takes the general renderer, 96 ms
    at 720p. When a frame takes longer than 1/rate_hz the camera runs at the rate it can, each frame
    still stamped at its capture time.
    """

    enabled: bool = True
    width: int = pydantic.Field(1280, gt=0)
    height: int = pydantic.Field(720, gt=0)
    rate_hz: float = pydantic.Field(30.0, gt=0)
    vertical_fov_deg: float = pydantic.Field(54.0, gt=1, lt=179, description="ZED Mini HD720: about 85 x 54 deg")
    min_depth_m: float = pydantic.Field(0.1, ge=0)
    max_depth_m: float = pydantic.Field(2.5, gt=0)
    depth_noise_m_at_1m: float = pydantic.Field(0.0, ge=0, description="stereo-like: sigma = this x depth^2")
    dropout_fraction: float = pydantic.Field(0.0, ge=0, lt=1, description="pixels randomly without reading")
    latency_s: float = pydantic.Field(0.0, ge=0)
    stereo: SimStereoConfig = SimStereoConfig()

    @pydantic.model_validator(mode="after")
    def _range(self) -> "SimCameraConfig":
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError(f"min_depth_m {self.min_depth_m} must be below max_depth_m {self.max_depth_m}")
        return self

    def intrinsics(self) -> PinholeCamera:
        return PinholeCamera.from_fov(math.radians(self.vertical_fov_deg), self.width, self.height)


class ExtraBox(_Model):
    """A solid in the simulated world that the splat scene lacks (a chair left in a passage).

    The camera sees it and the robot bumps into it; the generated 3DGS scene does not hold it, so
    change highlighting must find it. With `move_at_s` it jumps to `move_to_min_xy` (same size)
    that many simulated seconds after the start: something moved during the run.
    """

    name: str
    min_xy: tuple[float, float]
    max_xy: tuple[float, float]
    height_m: float = pydantic.Field(gt=0)
    color: tuple[float, float, float] = (0.9, 0.9, 0.9)
    move_at_s: float | None = pydantic.Field(None, ge=0)
    move_to_min_xy: tuple[float, float] | None = None

    @pydantic.model_validator(mode="after")
    def _move(self) -> "ExtraBox":
        if (self.move_at_s is None) != (self.move_to_min_xy is None):
            raise ValueError(f"extra box {self.name!r}: give move_at_s and move_to_min_xy together")
        return self


class BatteryModel(_Model):
    full_v: float = pydantic.Field(12.4, gt=0)
    empty_v: float = pydantic.Field(11.0, gt=0)
    drain_v_per_h: float = pydantic.Field(0.4, ge=0, description="at rest")
    drain_v_per_km: float = pydantic.Field(2.0, ge=0, description="extra, per distance driven")
    rate_hz: float = pydantic.Field(1.0, gt=0)


class SimLinkConfig(_Model):
    """The simulated robot (the embedded default)."""

    type: Literal["sim"] = "sim"
    maze: str = pydantic.Field(
        config_files.DEFAULT_MAZE,
        description="maze file; relative paths resolve against the app config's folder, then the shipped configs",
    )
    route: str = "A"
    start_pose: Pose2D | None = pydantic.Field(None, description="world pose at start; null: the route's start")
    seed: int = 0
    physics_hz: float = pydantic.Field(100.0, gt=0)
    speed_factor: float = pydantic.Field(1.0, gt=0, description="simulated seconds per wall second")
    manual_step: bool = pydantic.Field(False, description="no threads: the owner calls SimLink.step(dt)")
    robot: BurgerParams = BurgerParams()
    odometry: OdometryModel = OdometryModel()
    camera: SimCameraConfig = SimCameraConfig()
    transport: SimTransport = pydantic.Field(
        "rvl",
        description="how camera frames reach the server (rf.sim.transport): raw, depth as compressedDepth png | rvl, "
        "or stereo: a rendered left/right pair (camera.stereo) sent as JPEG and matched on the operator's side into "
        "the depth of the left camera (the camera's noise and dropout do not apply). "
        "rvl by default: the decode path a robot's compressedDepth takes, lossless on millimetres, and the cheapest "
        "(HD720: ~4 ms to encode, ~2.5 ms to decode; PNG costs several times that)",
    )
    battery: BatteryModel = BatteryModel()
    extra_boxes: list[ExtraBox] = pydantic.Field(
        default_factory=list, description="solids in the world but not in the splat scene (change highlighting)"
    )

    def maze_path(self, base_dir: str | pathlib.Path | None = None) -> pathlib.Path:
        """The maze file: absolute as given, else under `base_dir` if it is there, else a shipped one."""
        path = pathlib.Path(self.maze)
        if path.is_absolute():
            return path
        roots = ([pathlib.Path(base_dir)] if base_dir is not None else []) + [config_files.config_dir()]
        for root in roots:
            if (root / path).is_file():
                return root / path
        raise SimConfigError(f"maze file {self.maze!r} not found (looked in {' and '.join(map(str, roots))})")
