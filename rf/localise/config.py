"""`localise:` section of the app config: registering live depth to the splat map (map → odom)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TargetConfig(_Model):
    """Which Gaussians make the registration target, and how it is thinned.

    Only opaque, small Gaussians stand for surfaces: large or faint ones are fog and floaters.
    """

    min_opacity: float = Field(0.5, ge=0.0, le=1.0, description="sigmoid(opacity logit) a Gaussian needs")
    max_scale_m: float = Field(0.05, gt=0.0, le=10.0, description="largest std-dev a Gaussian may have")
    voxel_m: float = Field(0.03, ge=0.005, le=1.0, description="voxel grid the target's centres are thinned on")
    neighbours: int = Field(10, ge=4, le=50, description="neighbours each covariance is estimated from")


class ChangeConfig(_Model):
    """Live points the splat map does not explain, drawn in a highlight colour."""

    enabled: bool = True
    threshold_m: float = Field(0.05, gt=0.0, le=1.0, description="a point farther than this from every splat is new")
    grow_fraction: float = Field(
        0.4, gt=0.0, le=1.0,
        description="a point farther than this share of threshold_m from every splat is new when it lies within "
        "threshold_m of a new point (hysteresis: the foot of a box lies within threshold_m of the floor); 1 turns "
        "growing off",
    )
    grow_min_seeds: int = Field(
        50, ge=1, le=100_000, description="new points a cluster needs before its neighbours past grow_fraction join it",
    )
    cluster_radius_m: float = Field(0.03, gt=0.0, le=0.5, description="radius in which a new point's new neighbours are counted")
    min_neighbours: int = Field(3, ge=0, le=100, description="new neighbours a new point needs (speckle filter)")


class LocaliseConfig(_Model):
    """The localiser: GICP of each fused frame (in odom) to the splat target, gated and smoothed.

    Its output is `T_world_odom(t)`, REP-105's map → odom correction, which everything that places
    the robot or its points in the world uses in place of the fixed start pose.
    """

    enabled: bool = True
    rate_hz: float = Field(10.0, gt=0.0, le=60.0, description="most registrations per second (frames between are skipped)")
    source_voxel_m: float = Field(0.05, ge=0.005, le=1.0, description="voxel grid a live frame is thinned on before GICP")
    max_correspondence_m: float = Field(0.15, gt=0.0, le=2.0, description="farthest target point a source point pairs with")
    max_iterations: int = Field(20, ge=1, le=200)
    inlier_m: float = Field(0.03, gt=0.0, le=1.0, description="a source point this close to the target after alignment is an inlier")
    min_fitness: float = Field(0.5, ge=0.0, le=1.0, description="inlier share a registration needs to be trusted")
    min_points: int = Field(50, ge=6, le=100_000, description="thinned source points a registration needs")
    min_information: float = Field(
        1000.0, ge=0.0,
        description="eigenvalue of the (x, y, yaw at 1 m) registration Hessian below which the correction "
        "does not move along that direction (a corridor, a blank wall); 1/m²",
    )
    max_jump_m: float = Field(0.3, gt=0.0, le=5.0, description="a registration moving the robot further than this is refused")
    smoothing_s: float = Field(0.3, ge=0.0, le=10.0, description="time constant the shown correction follows the estimate with")
    max_rate_mps: float = Field(0.1, gt=0.0, le=5.0, description="fastest the shown correction moves the robot")
    max_rate_rps: float = Field(0.2, gt=0.0, le=5.0, description="fastest the shown correction turns the robot")
    threads: int = Field(1, ge=1, le=16, description="small_gicp threads per registration")
    target: TargetConfig = TargetConfig()
    changes: ChangeConfig = ChangeConfig()

    @model_validator(mode="after")
    def _enough_points_for_covariances(self) -> "LocaliseConfig":
        # A frame's covariances are estimated from target.neighbours of its own points; a frame with
        # fewer gets none (small_gicp leaves them unset), so min_points must refuse such frames.
        if self.min_points < self.target.neighbours:
            raise ValueError(f"min_points ({self.min_points}) must be at least target.neighbours "
                             f"({self.target.neighbours}): a frame's covariances are estimated from that many of its points")
        return self
