"""Zenoh key expressions for ROS 2 topics, as the two ROS 2 ↔ Zenoh routes name them.

- `ros2dds`: zenoh-bridge-ros2dds (zenoh-plugin-ros2dds 1.x, README "Namespace" and "Topics"
  sections): a topic is routed as its name without the leading slash, under the bridge's
  `namespace` when one is configured (`/bot1` + `/cmd_vel` → `bot1/cmd_vel`); the type is not
  part of the key.
- `rmw_zenoh`: rmw_zenoh_cpp (docs/design.md, "Topic and Service name mapping to Zenoh key
  expressions", Jazzy/Kilted branches): `<domain_id>/<fully qualified name>/<DDS type name>/<type
  hash>`, e.g. `0/bot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45…`. The hash is the
  type's RIHS01 hash (REP-2011), computed here from rosbags' message definitions; on Humble, which
  has no type hashes, rmw_zenoh writes `TypeHashNotSupported`. Subscriptions match any hash (`*`),
  so a robot on another distro is still heard; a type whose definition really differs then fails
  to deserialise and is counted as a bad message.
"""

from __future__ import annotations

from typing import Literal

from rf.links import ros2_cdr

KeyScheme = Literal["ros2dds", "rmw_zenoh"]

HUMBLE_TYPE_HASH = "TypeHashNotSupported"  # what rmw_zenoh on Humble puts in the hash position


def topic_path(namespace: str, topic: str) -> str:
    """`bot1/cmd_vel` from namespace `/bot1` and topic `/cmd_vel`; no leading or trailing slash."""
    parts = [p for p in f"{namespace}/{topic}".split("/") if p]
    if not parts:
        raise ValueError(f"topic {topic!r} has no name")
    return "/".join(parts)


def dds_type_name(ros_type: str) -> str:
    """`geometry_msgs::msg::dds_::Twist_` for `geometry_msgs/msg/Twist` (the DDS mangling rmw_zenoh keeps)."""
    package, _, name = ros2_cdr.full_type(ros_type).partition("/msg/")
    return f"{package}::msg::dds_::{name}_"


class TopicKeys:
    """The key expression of each topic, to publish on and to subscribe to, under one scheme."""

    def __init__(self, scheme: KeyScheme, namespace: str = "", domain_id: int = 0, distro: ros2_cdr.RosDistro = "humble") -> None:
        self.scheme = scheme
        self.namespace = namespace
        self.domain_id = domain_id
        self.distro = distro

    def publish_key(self, topic: str, ros_type: str) -> str:
        if self.scheme == "ros2dds":
            return topic_path(self.namespace, topic)
        type_hash = HUMBLE_TYPE_HASH if self.distro == "humble" else ros2_cdr.type_hash(self.distro, ros_type)
        return f"{self.domain_id}/{topic_path(self.namespace, topic)}/{dds_type_name(ros_type)}/{type_hash}"

    def subscribe_key(self, topic: str, ros_type: str) -> str:
        if self.scheme == "ros2dds":
            return topic_path(self.namespace, topic)
        return f"{self.domain_id}/{topic_path(self.namespace, topic)}/{dds_type_name(ros_type)}/*"
