"""The rosbridge link's stereo mode: the paper's stream, depth computed on the operator's side.

The robot publishes its rectified left and right colour images through image_transport's
`compressed` (JPEG `sensor_msgs/CompressedImage`, ~0.1–0.3 MB a HD720 image) with their
`sensor_msgs/CameraInfo` — nothing else of the camera. This part of the link subscribes those
four topics, keeps the newest camera_info of each side (the pair's geometry: `StereoCamera`, whose
baseline is in the right camera's `P[0, 3] = −fx · baseline`), pairs the images by stamp and hands
each pair to a `StereoWorker`, which matches it off the event loop and publishes the left camera's
depth as an `RgbdFrame` on the link's `rgbd` topic, placed with the robot's TF mount of the left
image's `header.frame_id`.

Throttling: rosbridge throttles each subscription on its own, so with `throttle_ms` the left and
right topics may forward images of different grabs, which never pair; set the camera's own rate
on the robot instead (ZED: `general.pub_frame_rate`) and leave `throttle_ms` at 0 here.
"""

from __future__ import annotations

import logging
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rf.fusion.errors import FusionInputError
from rf.fusion.stereo import StereoCamera, StereoMatcherConfig
from rf.links import ros_messages as rm
from rf.links.base import RgbdFrame
from rf.links.stereo_stream import StereoPair, StereoPairing, StereoWorker

log = logging.getLogger(__name__)


class RosbridgeStereoConfig(BaseModel):
    """`link.stereo:` the rectified pair topics (ZED ROS 2 wrapper 4.x names by default)."""

    model_config = ConfigDict(extra="forbid")

    left_topic: str = "/zed/zed_node/left/image_rect_color/compressed"
    right_topic: str = "/zed/zed_node/right/image_rect_color/compressed"
    left_info_topic: str = "/zed/zed_node/left/camera_info"
    right_info_topic: str = "/zed/zed_node/right/camera_info"
    pair_max_dt_ms: float = Field(1.0, ge=0.0, le=100.0, description="left and right stamps closer than this are one grab")
    throttle_ms: int = Field(0, ge=0, description="rosbridge throttle of each image topic (see the module: prefer the camera's rate)")
    matcher: StereoMatcherConfig = StereoMatcherConfig()


def _is_compressed(topic: str) -> bool:
    return topic.rstrip("/").endswith("/compressed")


class RosbridgeStereo:
    """The stereo topics of one `RosbridgeLink`: handlers, subscriptions and the matching worker.

    `publish` takes each matched frame (the link's `rgbd.publish`); `mount_of(msg)` gives the TF
    mount of a camera message (the link's), or None.
    """

    def __init__(self, config: RosbridgeStereoConfig, publish: Callable[[RgbdFrame], None], mount_of: Callable[[dict], Any]) -> None:
        self.config = config
        self._mount_of = mount_of
        self._infos: dict[str, dict] = {}
        self._camera: StereoCamera | None = None
        self.images_without_camera_info = 0  # images dropped while a side's CameraInfo had not arrived
        self.worker = StereoWorker(config.matcher, publish, "rosbridge-stereo")
        self.pairing = StereoPairing(config.pair_max_dt_ms / 1000.0, self._on_pair)

    def handlers(self) -> dict[str, Callable[[dict], None]]:
        c = self.config
        return {
            c.left_topic: lambda msg: self._on_image("left", msg),
            c.right_topic: lambda msg: self._on_image("right", msg),
            c.left_info_topic: lambda msg: self._on_info("left", msg),
            c.right_info_topic: lambda msg: self._on_info("right", msg),
        }

    def subscriptions(self, ros_type: Callable[[str, str], str]) -> list[tuple[str, str, dict]]:
        """(topic, type, options) of the four subscriptions; `ros_type(package, name)` spells types."""
        c = self.config
        heavy = {"queue_length": 1, "throttle_rate": c.throttle_ms}
        image_type = {t: ros_type("sensor_msgs", "CompressedImage" if _is_compressed(t) else "Image") for t in (c.left_topic, c.right_topic)}
        info_type = ros_type("sensor_msgs", "CameraInfo")
        return [
            (c.left_info_topic, info_type, {"queue_length": 1}),
            (c.right_info_topic, info_type, {"queue_length": 1}),
            (c.left_topic, image_type[c.left_topic], heavy),
            (c.right_topic, image_type[c.right_topic], heavy),
        ]

    def start(self) -> None:
        self.worker.start()

    def close(self) -> None:
        self.worker.close()

    # ---- handlers (the link's event loop: cheap, no decoding) ----------------------------------
    def _on_info(self, side: str, msg: dict) -> None:
        if self._infos.get(side) is not None and _same_geometry(self._infos[side], msg):
            return
        self._infos[side] = msg
        self._camera = None
        if len(self._infos) == 2:
            try:
                self._camera = StereoCamera.from_camera_infos(self._infos["left"], self._infos["right"])
            except FusionInputError as exc:
                raise rm.RosMessageError(f"stereo camera_info: {exc}") from exc
            log.info("stereo pair: %dx%d, fx %.1f px, baseline %.4f m", self._camera.left.width, self._camera.left.height,
                     self._camera.left.fx, self._camera.baseline_m)  # fmt: skip

    def _on_image(self, side: str, msg: dict) -> None:
        stamp_s = rm.header_stamp_s(msg)
        if "encoding" in msg:  # a raw sensor_msgs/Image (no /compressed): decoded here, cheap
            image, order = rm.color_from_image(msg)
            item: tuple = (image, order, msg)
        else:
            item = (bytes(rm.as_bytes(rm.field(msg, "data"))), "bgr", msg)
        if side == "left":
            self.pairing.add_left(stamp_s, item)
        else:
            self.pairing.add_right(stamp_s, item)

    def _on_pair(self, left: tuple, right: tuple, stamp_s: float) -> None:
        if self._camera is None:  # normal for the first images after (re)subscribing
            self.images_without_camera_info += 1
            if self.images_without_camera_info in (1, 100):
                log.info("stereo images wait for CameraInfo on %r and %r", self.config.left_info_topic, self.config.right_info_topic)
            return
        if left[1] != right[1] or isinstance(left[0], bytes) != isinstance(right[0], bytes):
            raise rm.RosMessageError("left and right stereo images differ in kind (one compressed, one raw, or colour orders)")
        self.worker.submit(StereoPair(stamp_s, left[0], right[0], self._camera, left[1], self._mount_of(left[2])))


def _same_geometry(a: dict, b: dict) -> bool:
    """Same image size and projection matrix (the rest of a CameraInfo does not change the pair)."""
    if (a.get("width"), a.get("height")) != (b.get("width"), b.get("height")):
        return False
    p_a, p_b = a.get("p", a.get("P")), b.get("p", b.get("P"))
    return p_a is not None and p_b is not None and np.array_equal(np.asarray(p_a, float), np.asarray(p_b, float))
