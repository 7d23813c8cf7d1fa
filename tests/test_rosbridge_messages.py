"""ROS message conversion (rf.links.ros_messages): images, stamps, CBOR typed arrays, point clouds."""

from __future__ import annotations

import base64
import json
import math
import struct

import cbor2
import cv2
import numpy as np
import pytest

from rf.frames import yaw_of
from rf.links import ros_messages as rm
from rf.links.base import VelocityCommand
from rf.links.color_pairing import ColorPairing


def image_msg(pixels: np.ndarray, encoding: str, pad: int = 0, bigendian: bool = False, b64: bool = False) -> dict:
    h, w = pixels.shape[:2]
    data = pixels.astype(pixels.dtype.newbyteorder(">" if bigendian else "<")).tobytes()
    row = len(data) // h
    rows = b"".join(data[i * row : (i + 1) * row] + b"\x00" * pad for i in range(h))
    return {
        "header": {"stamp": {"sec": 10, "nanosec": 500_000_000}, "frame_id": "cam"},
        "height": h, "width": w, "encoding": encoding, "is_bigendian": int(bigendian), "step": row + pad,
        "data": base64.b64encode(rows).decode() if b64 else rows,
    }


def test_stamps_ros1_and_ros2() -> None:
    assert rm.stamp_to_s({"sec": 3, "nanosec": 250_000_000}) == pytest.approx(3.25)
    assert rm.stamp_to_s({"secs": 3, "nsecs": 250_000_000}) == pytest.approx(3.25)
    assert rm.stamp_to_s(rm.ros_stamp(1.75, 1)) == pytest.approx(1.75)
    with pytest.raises(rm.RosMessageError, match="neither"):
        rm.stamp_to_s({"seconds": 1})


@pytest.mark.parametrize("bigendian", [False, True])
@pytest.mark.parametrize("pad", [0, 6])
def test_depth_16uc1_honours_step_and_endianness(bigendian: bool, pad: int) -> None:
    depth = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000 + 7)
    out, scale = rm.depth_from_image(image_msg(depth, "16UC1", pad=pad, bigendian=bigendian, b64=True))
    assert scale == 0.001 and out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth)


def test_depth_32fc1_metres() -> None:
    depth = np.array([[0.5, np.nan], [1.25, 2.0]], dtype=np.float32)
    out, scale = rm.depth_from_image(image_msg(depth, "32FC1", pad=4))
    assert scale == 1.0
    np.testing.assert_array_equal(out, depth)


@pytest.mark.parametrize("encoding, order", [("rgb8", "rgb"), ("bgr8", "bgr"), ("rgba8", "rgb"), ("bgra8", "bgr")])
def test_colour_encodings(encoding: str, order: str) -> None:
    channels = 4 if encoding.endswith("a8") else 3
    pixels = np.random.default_rng(0).integers(0, 256, (5, 7, channels), dtype=np.uint8)
    out, got_order = rm.color_from_image(image_msg(pixels, encoding, pad=3))
    assert got_order == order and out.shape == (5, 7, 3)
    np.testing.assert_array_equal(out, pixels[:, :, :3])


def test_compressed_png_and_jpeg() -> None:
    bgr = np.zeros((16, 16, 3), dtype=np.uint8)
    bgr[:, :8] = (255, 0, 0)
    for ext in (".png", ".jpg"):
        ok, blob = cv2.imencode(ext, bgr)
        out, order = rm.color_from_compressed({"format": ext[1:], "data": blob.tobytes()})
        assert order == "bgr" and out.shape == (16, 16, 3)
        assert abs(int(out[4, 2, 0]) - 255) < 10
    with pytest.raises(rm.RosMessageError, match="could not be decoded"):
        rm.color_from_compressed({"format": "jpeg", "data": b"not a jpeg"})


@pytest.mark.parametrize(
    "change, message",
    [
        ({"data": b"\x00" * 10}, "expected step"),
        ({"step": 2}, "shorter than"),
        ({"encoding": "yuv422"}, "must be 16UC1 or 32FC1"),
        ({"height": -1}, "height"),
        ({"data": "!!!notbase64"}, "base64"),
        ({"width": "4"}, "width"),
    ],
)
def test_bad_images_raise_one_error_type(change: dict, message: str) -> None:
    msg = image_msg(np.zeros((3, 4), dtype=np.uint16), "16UC1")
    msg.update(change)
    with pytest.raises(rm.RosMessageError, match=message):
        rm.depth_from_image(msg)


def test_unknown_encoding_is_named() -> None:
    msg = image_msg(np.zeros((3, 4, 3), dtype=np.uint8), "rgb8")
    msg["encoding"] = "yuv422"
    with pytest.raises(rm.RosMessageError, match="unsupported image encoding 'yuv422'"):
        rm.color_from_image(msg)


def test_cbor_typed_arrays_and_raw_bytes() -> None:
    k = np.array([500.0, 0, 320, 0, 500, 240, 0, 0, 1])
    frame = cbor2.dumps({"op": "publish", "topic": "/info", "msg": {
        "k": cbor2.CBORTag(86, k.astype("<f8").tobytes()),
        "ints": cbor2.CBORTag(78, struct.pack("<3i", -1, 0, 7)),
        "data": b"\x01\x02", "height": 480, "width": 640,
    }})
    message = rm.decode_frame(frame)
    msg = message["msg"]
    np.testing.assert_array_equal(msg["k"], k)
    np.testing.assert_array_equal(msg["ints"], [-1, 0, 7])
    assert rm.as_bytes(msg["data"]) == b"\x01\x02"
    camera = rm.camera_from_info(msg)
    assert (camera.fx, camera.cy, camera.width) == (500.0, 240.0, 640)
    with pytest.raises(rm.RosMessageError, match="CBOR"):
        rm.decode_frame(b"\xff\x00garbage")


def test_camera_info_ros1_uppercase_and_errors() -> None:
    info = {"K": [400, 0, 100, 0, 410, 80, 0, 0, 1], "width": 200, "height": 160}
    assert rm.camera_from_info(info).fy == 410
    with pytest.raises(rm.RosMessageError, match="CameraInfo"):
        rm.camera_from_info({"k": [1, 2, 3], "width": 10, "height": 10})


def test_decode_frame_rejects_non_operations() -> None:
    for frame in ("[1, 2]", '{"op": 5}', "{not json"):
        with pytest.raises(rm.RosMessageError):
            rm.decode_frame(frame)


def test_odometry_message() -> None:
    yaw = 0.7
    msg = {
        "header": {"stamp": {"secs": 100, "nsecs": 0}},
        "pose": {"pose": {"position": {"x": 1.0, "y": 2.0, "z": 0.0},
                          "orientation": {"x": 0.0, "y": 0.0, "z": 2 * math.sin(yaw / 2), "w": 2 * math.cos(yaw / 2)}}},
        "twist": {"twist": {"linear": {"x": 0.1}, "angular": {"z": -0.2}}},
    }
    odo = rm.odometry_from_msg(msg)
    assert odo.stamp_s == 100.0 and odo.linear_mps == 0.1 and odo.angular_rps == -0.2
    assert yaw_of(odo.T_odom_base) == pytest.approx(yaw)  # quaternion normalised
    np.testing.assert_allclose(odo.T_odom_base.translation(), [1, 2, 0])
    msg["pose"]["pose"]["position"]["x"] = "one"
    with pytest.raises(rm.RosMessageError, match="position.x"):
        rm.odometry_from_msg(msg)


def test_battery_percentage_scales() -> None:
    base = {"header": {"stamp": {"sec": 1, "nanosec": 0}}, "voltage": 11.9}
    assert rm.battery_from_msg({**base, "percentage": 0.5}).percentage == 0.5
    assert rm.battery_from_msg({**base, "percentage": 87.0}).percentage == pytest.approx(0.87)
    assert rm.battery_from_msg({**base, "percentage": float("nan")}).percentage is None


def pointcloud(points: np.ndarray, rgb: int, frame_id: str, datatype_rgb: int = 7) -> dict:
    n = len(points)
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("pad", "V4"), ("rgb", "<u4"), ("tail", "V12")])
    rec["x"], rec["y"], rec["z"], rec["rgb"] = points[:, 0], points[:, 1], points[:, 2], rgb
    fields = [{"name": n_, "offset": o, "datatype": 7, "count": 1} for n_, o in (("x", 0), ("y", 4), ("z", 8))]
    fields.append({"name": "rgb", "offset": 16, "datatype": datatype_rgb, "count": 1})
    return {"header": {"stamp": {"sec": 5, "nanosec": 0}, "frame_id": frame_id}, "height": 1, "width": n,
            "fields": fields, "is_bigendian": False, "point_step": 32, "row_step": 32 * n, "data": rec.tobytes()}


def test_pointcloud2_offsets_colour_and_axes() -> None:
    pts = np.array([[1.0, 2.0, 3.0], [np.nan, 0, 0], [0.5, -0.5, 2.0]], dtype=np.float32)
    frame = rm.points_from_pointcloud2(pointcloud(pts, 0x00FF8001, "cam_optical_frame", datatype_rgb=6))
    np.testing.assert_array_equal(frame.points_camera, pts[[0, 2]])  # NaN row dropped
    assert tuple(frame.colors[0]) == (255, 128, 1)
    # Body axes (x forward, y left, z up) → optical (x right, y down, z forward).
    body = rm.points_from_pointcloud2(pointcloud(np.array([[2.0, 1.0, 0.5]], np.float32), 0, "zed_left_camera_frame"), axes="body")
    np.testing.assert_allclose(body.points_camera[0], [-1.0, -0.5, 2.0])
    bad = pointcloud(pts, 0, "x")
    bad["data"] = bad["data"][:-1]
    with pytest.raises(rm.RosMessageError, match="row_step"):
        rm.points_from_pointcloud2(bad)


def test_twist_messages_roundtrip() -> None:
    cmd = VelocityCommand(0.1, -0.4)
    plain = rm.twist_msg(cmd, stamped=False, ros_version=2, stamp_s=0.0)
    stamped2 = rm.twist_msg(cmd, stamped=True, ros_version=2, stamp_s=12.5)
    stamped1 = rm.twist_msg(cmd, stamped=True, ros_version=1, stamp_s=12.5)
    assert stamped2["header"]["stamp"] == {"sec": 12, "nanosec": 500_000_000}
    assert stamped1["header"]["stamp"] == {"secs": 12, "nsecs": 500_000_000} and "seq" in stamped1["header"]
    for m in (plain, stamped1, stamped2):
        assert rm.velocity_from_twist(json.loads(json.dumps(m))) == cmd


def test_colour_pairing_picks_nearest_stamp_and_stays_bounded() -> None:
    out: list[tuple] = []
    pairing = ColorPairing(0.05, lambda d, c: out.append((d, c)))
    pairing.add_color(0.98, "c0.98")
    pairing.add_depth(1.00, "d1.00")  # 0.98 is within 50 ms, but a closer colour may follow
    assert out == []
    pairing.add_color(1.01, "c1.01")
    assert out == [("d1.00", "c1.01")]
    pairing.add_depth(2.00, "d2.00")  # no colour near 2.0 yet …
    pairing.add_color(2.20, "c2.20")  # … and now none can come
    assert out[-1] == ("d2.00", None)
    for i in range(20):  # no colour at all: the pending queue does not grow without bound
        pairing.add_depth(3.0 + i, f"d{i}")
    assert len(pairing._depth) <= 4


def test_shipped_config_parses_and_config_rejects_unknown_fields() -> None:
    import pathlib

    import pydantic

    from rf.config import load_config
    from rf.links.rosbridge import RosbridgeLinkConfig

    cfg = load_config(pathlib.Path(__file__).resolve().parent.parent / "configs" / "turtlebot3_rosbridge.yaml")
    assert isinstance(cfg.link, RosbridgeLinkConfig)
    assert cfg.link.depth_topic == "/zed/zed_node/depth/depth_registered/compressedDepth" and cfg.link.compression == "cbor"
    with pytest.raises(pydantic.ValidationError, match="cmd_vel_topik"):
        RosbridgeLinkConfig(cmd_vel_topik="/cmd_vel")
    with pytest.raises(pydantic.ValidationError):
        RosbridgeLinkConfig(ros_version=3)
    with pytest.raises(pydantic.ValidationError, match="camera_info_topic"):
        RosbridgeLinkConfig(depth_topic="/depth")
