"""The rosbridge link's stereo mode against the rosbridge test peer publishing a ZED-like pair."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rf.camera import PinholeCamera
from rf.fusion.stereo import StereoCamera, StereoMatcherConfig
from rf.links import ros_messages as rm
from rf.links.base import RgbdFrame
from rf.links.rosbridge import RosbridgeLink, RosbridgeLinkConfig
from rf.links.rosbridge_stereo import RosbridgeStereo, RosbridgeStereoConfig
from support import wait_for
from test_rosbridge import open_link, server_factory  # noqa: F401  (fixtures)

STEREO = {"matcher": {"scale": 1.0, "min_depth_m": 0.3}}  # the peer's 320 x 180 pair, matched as sent


@pytest.mark.parametrize("compression", ["none", "cbor"])
def test_stereo_pair_becomes_depth_of_the_left_camera(server_factory, open_link, compression) -> None:  # noqa: F811
    server = server_factory("--stereo", "--width", "320", "--height", "180", "--camera-hz", "10", "--stereo-depth-m", "1.2")
    link = open_link(server.url, stereo=STEREO, compression=compression, odom_topic=None, battery_topic=None)
    frames: list[RgbdFrame] = []
    lock = threading.Lock()

    def add(frame: RgbdFrame) -> None:
        with lock:
            frames.append(frame)

    link.rgbd.subscribe(add)
    wait_for(lambda: len(frames) >= 3, timeout_s=40, what="three stereo frames")  # generous: a loaded 2-core machine
    with lock:
        frame = frames[-1]
    assert frame.depth.shape == (180, 320) and frame.depth.dtype == np.float32
    assert frame.color.shape == (180, 320, 3) and frame.color_order == "bgr"
    assert frame.camera.width == 320 and frame.camera.fx == pytest.approx(320 / (2 * np.tan(np.radians(42.5))))
    # The plane 1.2 m ahead, from the pair alone: nearly everywhere it can be matched (the left
    # band of `num_disparities` columns has no partner in the right image).
    matchable = frame.depth[:, 80:]
    assert np.isfinite(matchable).mean() > 0.9
    # d = 9.17 px here; SGBM's sub-pixel estimate locks toward whole pixels by up to ~0.1 px (1.4 cm).
    assert np.nanmedian(matchable) == pytest.approx(1.2, abs=0.02)
    assert np.nanpercentile(np.abs(matchable - 1.2), 95) < 0.03
    assert abs(frame.stamp_s - time.time()) < 2.0  # the images' capture stamp (the peer's wall clock)
    assert link._stereo is not None and link._stereo.worker.stats.failed == 0


def test_stereo_waits_for_both_camera_infos_and_never_pairs_different_grabs() -> None:
    """Driven message by message (the link's handlers, no socket): images before the pair's
    CameraInfo are dropped; a right image of another stamp is not the left's partner."""
    submitted = []
    stereo = RosbridgeStereo(RosbridgeStereoConfig(), submitted.append, lambda msg: None)
    stereo.worker.submit = submitted.append  # what would be matched
    handlers = stereo.handlers()
    c = stereo.config
    left_info, right_info = StereoCamera(PinholeCamera(300.0, 300.0, 159.5, 89.5, 320, 180), 0.063, 159.5).camera_infos()

    def image(sec: int, nanosec: int) -> dict:
        return {"header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": "zed_left_camera_optical_frame"},
                "format": "jpeg", "data": b"\xff\xd8jpeg"}  # fmt: skip

    handlers[c.left_topic](image(1, 0))
    handlers[c.right_topic](image(1, 0))
    assert submitted == [] and stereo.images_without_camera_info == 1
    handlers[c.left_info_topic]({"header": {}, **left_info})
    handlers[c.left_topic](image(2, 0))
    handlers[c.right_topic](image(2, 0))
    assert submitted == [] and stereo.images_without_camera_info == 2  # the right's info is missing still
    handlers[c.right_info_topic]({"header": {}, **right_info})
    handlers[c.left_topic](image(3, 0))
    handlers[c.right_topic](image(3, 33_000_000))  # the next grab's right image
    handlers[c.right_topic](image(3, 0))
    assert len(submitted) == 1 and submitted[0].stamp_s == 3.0
    assert submitted[0].camera.baseline_m == pytest.approx(0.063)
    with pytest.raises(rm.RosMessageError, match="baseline"):
        handlers[c.right_info_topic]({"header": {}, **left_info})  # the left's info on the right topic
    handlers[c.left_topic](image(4, 0))
    handlers[c.right_topic](image(4, 0))
    assert len(submitted) == 1 and stereo.images_without_camera_info == 3  # no pair geometry: not matched


def test_stereo_config_subscribes_the_four_topics_with_their_types() -> None:
    stereo = RosbridgeStereo(RosbridgeStereoConfig(throttle_ms=50), lambda f: None, lambda m: None)
    subs = {topic: (type_name, options) for topic, type_name, options in stereo.subscriptions(lambda p, n: f"{p}/msg/{n}")}
    assert subs["/zed/zed_node/left/image_rect_color/compressed"] == ("sensor_msgs/msg/CompressedImage", {"queue_length": 1, "throttle_rate": 50})
    assert subs["/zed/zed_node/right/camera_info"][0] == "sensor_msgs/msg/CameraInfo"
    raw = RosbridgeStereo(RosbridgeStereoConfig(left_topic="/l/image_rect_color", right_topic="/r/image_rect_color"), lambda f: None, lambda m: None)
    assert {t: ty for t, ty, _ in raw.subscriptions(lambda p, n: f"{p}/{n}")}["/l/image_rect_color"] == "sensor_msgs/Image"
    link = RosbridgeLink(RosbridgeLinkConfig(stereo={"matcher": StereoMatcherConfig(scale=0.25).model_dump()}))
    assert "/zed/zed_node/left/camera_info" in link._handlers
    link.close()


def test_shipped_stereo_config_loads_as_the_papers_set_up() -> None:
    import pydantic

    from rf import config_files
    from rf.config import load_config

    config = load_config(config_files.packaged("turtlebot3_zedm_stereo.yaml"))
    assert config.link.type == "rosbridge" and config.link.depth_topic is None
    stereo = config.link.stereo
    assert stereo.left_topic == "/zed/zed_node/left/image_rect_color/compressed" and stereo.throttle_ms == 0
    assert stereo.matcher.scale == 1.0 and config.fusion.min_range_m == stereo.matcher.min_depth_m
    with pytest.raises(pydantic.ValidationError, match="odd"):
        StereoMatcherConfig(block_size=4)
