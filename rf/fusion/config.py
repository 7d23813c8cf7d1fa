"""`fusion:` section of the app config: how depth frames become live world points."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class FusionConfig(BaseModel):
    """Settings of `FusionPipeline`.

    Range limits apply to the depth along the optical axis (z), like Open3D's `depth_trunc` and the
    ZED's depth range; the paper used 0.1–2.5 m.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_range_m: float = Field(0.1, ge=0.0, le=50.0, description="nearest depth kept (z, metres)")
    max_range_m: float = Field(2.5, gt=0.0, le=50.0, description="farthest depth kept (z, metres)")
    voxel_size_m: float = Field(
        0.01, ge=0.0, le=1.0, description="edge of the world-aligned voxel grid; 0 turns the grid off"
    )
    voxel_mode: Literal["first", "mean"] = Field(
        "first",
        description="which point stands for a voxel: the first pixel in raster order (an exact, "
        "reprojectable measurement; fastest) or the mean of its points and colours (Open3D's choice)",
    )
    max_points: int = Field(150_000, ge=1, le=5_000_000, description="points a published cloud may hold")
    trail_frames: int = Field(0, ge=0, le=60, description="older frames kept (in world space) and faded")
    trail_fade: float = Field(
        0.6, ge=0.0, le=1.0, description="how far the oldest trail frame's colours are blended toward grey"
    )
    wait_for_pose_s: float = Field(
        0.5, ge=0.0, le=5.0,
        description="how long a frame waits for odometry covering its capture time (at least the odometry's lag "
                    "behind the camera); frames wait in a queue, so this delays each frame, not the frame rate",
    )
    pose_buffer_s: float = Field(10.0, gt=0.0, le=600.0, description="odometry history kept")
    pose_max_gap_s: float = Field(
        1.0, gt=0.0, le=60.0, description="two odometry samples further apart than this are not interpolated"
    )
    colour_mode: Literal["height", "range"] = Field(
        "height", description="how points are coloured when a frame has no colour image"
    )
    height_colour_range_m: tuple[float, float] = Field(
        (0.0, 1.5), description="world z mapped onto the colormap in 'height' mode (bottom, top)"
    )

    @model_validator(mode="after")
    def _check_ranges(self) -> "FusionConfig":
        if self.max_range_m <= self.min_range_m:
            raise ValueError(f"max_range_m ({self.max_range_m}) must exceed min_range_m ({self.min_range_m})")
        if 0.0 < self.voxel_size_m < 0.001:
            raise ValueError(f"voxel_size_m must be 0 (off) or at least 0.001 m, not {self.voxel_size_m}")
        lo, hi = self.height_colour_range_m
        if not hi > lo:
            raise ValueError(f"height_colour_range_m must be (bottom, top) with top > bottom, not {(lo, hi)}")
        return self
