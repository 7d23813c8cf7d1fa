"""The shipped robot configs (one per README robot set-up) load, and ask for a camera stream that
fits a 20 Mbit/s Wi-Fi: compressedDepth depth, JPEG colour, at most 15 Hz, back-pressure on — the
shape bench/bench_uplink.py measures at ~16 Mbit/s for 15 Hz fused."""

from __future__ import annotations

import pytest

from rf import config_files
from rf.config import load_config
from rf.links.rosbridge import RosbridgeLinkConfig, _candidates

ROBOT_CONFIGS = ["turtlebot3_rosbridge.yaml", "turtlebot3_realsense_oakd.yaml"]


@pytest.mark.parametrize("name", ROBOT_CONFIGS)
def test_each_robot_setup_config_loads_with_a_stream_that_fits_20_mbit(name: str) -> None:
    config = load_config(config_files.packaged(name))
    link = config.link
    assert isinstance(link, RosbridgeLinkConfig)
    assert all(t.endswith("/compressedDepth") for t in _candidates(link.depth_topic))
    assert all(t.endswith("/compressed") for t in _candidates(link.color_topic))
    assert _candidates(link.camera_info_topic) and link.pointcloud_topic is None
    assert link.throttle_ms >= 60 and link.backpressure and link.compression == "cbor"
    assert config.fusion.voxel_size_m == 0.01 and config.fusion.max_range_m == 2.5


def test_the_zed_config_names_the_wrapper_topics() -> None:
    link = load_config(config_files.packaged("turtlebot3_rosbridge.yaml")).link
    assert link.depth_topic == "/zed/zed_node/depth/depth_registered/compressedDepth"
    assert link.camera_info_topic == "/zed/zed_node/depth/camera_info"
    assert _candidates(link.color_topic)[0] == "/zed/zed_node/rgb/color/rect/image/compressed"  # wrapper 5.1+


def test_the_burger_config_tries_realsense_then_oakd() -> None:
    link = load_config(config_files.packaged("turtlebot3_realsense_oakd.yaml")).link
    for role in ("depth_topic", "camera_info_topic", "color_topic"):
        names = _candidates(getattr(link, role))
        assert [n.split("/")[1] for n in names] == ["camera", "oak"], role
