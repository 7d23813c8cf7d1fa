"""The `link:` settings the ROS links share (rosbridge, Zenoh): topics, frames, reconnect,
the command watchdog, idle zeros and the localiser's map → odom. Each link's config extends it."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class RosLinkConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    cmd_vel_topic: str = "/cmd_vel"
    cmd_frame_id: str = "base_link"
    odom_topic: str | None = "/odom"
    battery_topic: str | None = "/battery_state"
    # T_base_camera from the robot's static TF tree, base_frame → the depth image's header.frame_id;
    # null: robot.camera_mount from the config (which, when given, also overrides the TF).
    tf_static_topic: str | None = "/tf_static"
    base_frame: str = "base_footprint"
    pair_max_dt_ms: float = Field(50.0, gt=0)  # depth and colour closer than this belong together
    reconnect_min_s: float = Field(0.25, gt=0)
    reconnect_max_s: float = Field(3.0, gt=0)
    # Defence in depth under the arbiter: a moving command not renewed for this long is followed by
    # a zero from the link (TurtleBot3's ROS 2 node keeps the last cmd_vel forever). None disables.
    command_timeout_ms: int | None = Field(500, gt=0)
    # After the last moving command, this many zeros go out (a lost message must not leave the robot
    # moving), then the link falls quiet until the next moving command.
    idle_zero_count: int = Field(5, ge=1, le=100)
    # The localiser's correction for the robot's TF tree; null: not published (the robot may run a
    # localiser of its own, which owns map → odom).
    map_to_odom_topic: str | None = None
    map_frame: str = "map"
    odom_frame: str = "odom"
    map_to_odom_rate_hz: float = Field(10.0, gt=0, le=100)

    @model_validator(mode="after")
    def _reconnect_range(self) -> "RosLinkConfig":
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        return self
