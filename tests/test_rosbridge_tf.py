"""The camera mount from the robot's `/tf_static`, ZED wrapper 5.x names, and the YAML override."""

from __future__ import annotations

import numpy as np
import pytest
import viser.transforms as vtf

from rf.config import parse_config
from rf.frames import R_BODY_OPTICAL
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.links.base import Odometry, PointCloudFrame, RgbdFrame
from rf.links.tf_static import StaticTransforms, is_optical_frame
from server.scene_source import make_link
from support import wait_for
from test_rosbridge import open_link, server_factory  # noqa: F401  (fixtures)

# The peer's tree: base_footprint → base_link (z 0.010) → zed_camera_link (x 0.064, z 0.150)
# → zed_left_camera_frame (y 0.0315: the ZED Mini's left sensor) → the optical frame.
PEER_MOUNT_M = (0.064, 0.0315, 0.160)
ZED5_FRAME = "zed_left_camera_frame_optical"
ZED5_COLOR = "/zed/zed_node/rgb/color/rect/image"


def test_optical_frame_names() -> None:
    assert is_optical_frame("zed_left_camera_optical_frame")  # ROS convention, ZED wrapper ≤ 4.x
    assert is_optical_frame("zed_left_camera_frame_optical")  # ZED ROS 2 wrapper 5.x
    assert not is_optical_frame("zed_left_camera_frame")
    assert not is_optical_frame("base_link")


def tf(parent: str, child: str, xyz, xyzw) -> dict:
    return {"header": {"frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", xyz)), "rotation": dict(zip("xyzw", xyzw))}}  # fmt: skip


def test_static_tree_chains_to_the_base_and_turns_body_frames_optical() -> None:
    tree = StaticTransforms("base_footprint")
    assert tree.mount("cam_optical_frame") is None  # nothing yet
    yaw90 = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    tree.add({"transforms": [tf("base_footprint", "/base_link", (1.0, 0.0, 0.0), yaw90)]})
    tree.add({"transforms": [tf("base_link", "cam", (0.5, 0.0, 0.2), (0, 0, 0, 1)),
                             tf("cam", "cam_optical_frame", (0, 0, 0), (-0.5, 0.5, -0.5, 0.5))]})  # fmt: skip
    optical = tree.mount("cam_optical_frame")
    assert np.allclose(optical.translation(), [1.0, 0.5, 0.2])  # (0.5, 0, 0.2) turned 90° left, then +x 1
    assert np.allclose(optical.rotation().as_matrix(), vtf.SO3.from_z_radians(np.pi / 2).as_matrix() @ R_BODY_OPTICAL)
    body = tree.mount("cam")  # a cloud in body axes, which the link turns into optical axes
    assert np.allclose(body.as_matrix(), optical.as_matrix())
    assert np.allclose(tree.mount("cam", optical=True).rotation().as_matrix(), vtf.SO3.from_z_radians(np.pi / 2).as_matrix())
    with pytest.raises(ValueError, match="not a quaternion"):
        tree.add({"transforms": [tf("base_link", "bad", (0, 0, 0), (0, 0, 0, 0))]})
    tree.add({"transforms": [tf("a", "b", (0, 0, 0), (0, 0, 0, 1)), tf("b", "a", (0, 0, 0), (0, 0, 0, 1))]})
    assert tree.mount("a_optical_frame") is None and tree.lookup("a") is None  # a loop never hangs


def assert_peer_mount(T: vtf.SE3 | None) -> None:
    assert T is not None, "no mount from /tf_static"
    assert np.allclose(T.translation(), PEER_MOUNT_M, atol=1e-9), T.translation()
    assert np.allclose(T.rotation().as_matrix(), R_BODY_OPTICAL, atol=1e-9)


def test_depth_frames_carry_the_mount_and_zed5_names_are_discovered(server_factory, open_link) -> None:
    server = server_factory("--tf-static", "--camera-frame", ZED5_FRAME)
    link = open_link(
        server.url,
        depth_topic=["/zed/zed_node/depth/depth_registered", "/camera/depth/image"],
        camera_info_topic=["/zed/zed_node/depth/camera_info", "/camera/depth/camera_info"],
        color_topic=[ZED5_COLOR, "/camera/color/image"],
    )
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: any(f.T_base_camera is not None and f.color is not None for f in frames), 10.0, "a placed frame")
    assert link.topics == {"depth_topic": "/camera/depth/image", "camera_info_topic": "/camera/depth/camera_info",
                           "color_topic": "/camera/color/image", "pointcloud_topic": None}  # fmt: skip
    assert_peer_mount(frames[-1].T_base_camera)


@pytest.mark.parametrize("frame_id", [ZED5_FRAME, "zed_left_camera_optical_frame"])
def test_pointcloud_in_either_optical_frame_name(server_factory, open_link, frame_id: str) -> None:
    server = server_factory("--pointcloud", "--tf-static", "--camera-frame", frame_id)
    link = open_link(server.url, pointcloud_topic="/camera/points")
    clouds: list[PointCloudFrame] = []
    link.points.subscribe(clouds.append)
    wait_for(lambda: any(c.T_base_camera is not None for c in clouds), 10.0, "a placed cloud")
    assert np.allclose(clouds[-1].points_camera[:, 2], 1.0)  # read as optical: z forward to the wall
    assert_peer_mount(clouds[-1].T_base_camera)


def test_no_tf_means_the_configured_mount(server_factory, open_link) -> None:
    server = server_factory()  # publishes no /tf_static
    link = open_link(server.url, depth_topic="/camera/depth/image", camera_info_topic="/camera/depth/camera_info")
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: len(frames) >= 2, 10.0, "frames")
    assert all(f.T_base_camera is None for f in frames)


def test_fusion_places_a_frame_with_its_own_mount() -> None:
    from rf.camera import PinholeCamera

    configured = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_matrix(R_BODY_OPTICAL), np.array([0.08, 0.0, 0.16]))
    poses = PoseBuffer(2.0, 2.0)
    for t in (0.0, 1.0):
        poses.add(Odometry(t, vtf.SE3.identity(), 0.0, 0.0))
    pipeline = FusionPipeline(FusionConfig(), configured, vtf.SE3.identity(), poses)
    depth = np.ones((4, 4), np.float32)
    camera = PinholeCamera(fx=4.0, fy=4.0, cx=1.5, cy=1.5, width=4, height=4)
    tf_mount = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_matrix(R_BODY_OPTICAL), np.array(PEER_MOUNT_M))
    assert np.allclose(pipeline.T_world_camera_at(RgbdFrame(0.5, depth, 1.0, camera)).translation(), [0.08, 0.0, 0.16])
    placed = pipeline.T_world_camera_at(RgbdFrame(0.5, depth, 1.0, camera, T_base_camera=tf_mount))
    assert np.allclose(placed.translation(), PEER_MOUNT_M)


ROSBRIDGE = {"link": {"type": "rosbridge", "url": "ws://127.0.0.1:9", "depth_topic": "/d", "camera_info_topic": "/i"}}


@pytest.mark.parametrize(("robot", "reads_tf"), [({}, True), ({"camera_mount": {"left_m": 0.0315}}, False)])
def test_a_configured_mount_overrides_the_tf(tmp_path, robot: dict, reads_tf: bool) -> None:
    config = parse_config({**ROSBRIDGE, "robot": robot, "scene": {"enabled": False}}, tmp_path)
    link = make_link(config, config.robot.camera_mount.T_base_camera())
    assert (link.config.tf_static_topic == "/tf_static") is reads_tf
