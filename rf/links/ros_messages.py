"""ROS messages as rosbridge delivers them (JSON or CBOR dicts) ↔ the link's own types.

Pure functions, no I/O, shared by the rosbridge link, its test server and the benchmark.
- `uint8[]` fields arrive as base64 text in JSON and as raw bytes in CBOR (`as_bytes` takes both).
- Numeric arrays (CameraInfo `k`, covariances) arrive as lists in JSON and as RFC 8746 typed-array
  tags in CBOR; `decode_cbor` turns those tags into numpy arrays.
- Stamps: ROS 2 `{sec, nanosec}`, ROS 1 `{secs, nsecs}`; both are seconds on the robot's clock,
  which we take to be `time.time()` (run chrony/NTP between robot and operator machine).
Bad input raises `RosMessageError` naming the field and the problem.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from typing import Any, Mapping

import cbor2
import cv2
import numpy as np
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.frames import R_BODY_OPTICAL
from rf.links.base import BatteryState, Odometry, PointCloudFrame, VelocityCommand


class RosMessageError(ValueError):
    """A rosbridge frame or ROS message that cannot be understood."""


# ---- frames ------------------------------------------------------------------------------------

# RFC 8746 typed-array tags → numpy dtype (rosbridge packs little-endian; accept both orders).
_TYPED_ARRAY_TAGS = {
    64: "u1", 68: "u1", 72: "i1",
    65: ">u2", 66: ">u4", 67: ">u8", 69: "<u2", 70: "<u4", 71: "<u8",
    73: ">i2", 74: ">i4", 75: ">i8", 77: "<i2", 78: "<i4", 79: "<i8",
    80: ">f2", 81: ">f4", 82: ">f8", 84: "<f2", 85: "<f4", 86: "<f8",
}


def _tag_hook(*args: Any) -> Any:
    # cbor2 5.x calls hook(decoder, tag), 6.x calls hook(tag, immutable): find the tag either way.
    tag = next(a for a in args if isinstance(a, cbor2.CBORTag))
    dtype = _TYPED_ARRAY_TAGS.get(tag.tag)
    if dtype is None or not isinstance(tag.value, (bytes, bytearray)):
        return tag
    if len(tag.value) % np.dtype(dtype).itemsize:
        raise RosMessageError(f"CBOR typed array (tag {tag.tag}) of {len(tag.value)} bytes is not whole elements")
    return np.frombuffer(tag.value, dtype=dtype)


def decode_cbor(data: bytes) -> Any:
    try:
        return cbor2.loads(data, tag_hook=_tag_hook)
    except RosMessageError:
        raise
    except Exception as exc:  # cbor2 raises several types for bad input
        raise RosMessageError(f"invalid CBOR frame: {exc}") from exc


def decode_frame(frame: str | bytes) -> dict:
    """One websocket frame (JSON text or CBOR binary) as a rosbridge operation dict."""
    if isinstance(frame, str):
        try:
            message = json.loads(frame)
        except json.JSONDecodeError as exc:
            raise RosMessageError(f"invalid JSON frame: {exc}") from exc
    else:
        message = decode_cbor(frame)
    if not isinstance(message, dict) or not isinstance(message.get("op"), str):
        raise RosMessageError("frame is not an object with a string 'op'")
    return message


# ---- field helpers -----------------------------------------------------------------------------

def field(msg: Any, path: str) -> Any:
    """`msg["a"]["b"]` for path "a.b", with an error naming the missing part."""
    value = msg
    for key in path.split("."):
        if not isinstance(value, Mapping) or key not in value:
            raise RosMessageError(f"message has no field '{path}'")
        value = value[key]
    return value


def number(msg: Any, path: str) -> float:
    value = field(msg, path)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RosMessageError(f"field '{path}' must be a number, not {type(value).__name__}")
    return float(value)


def integer(msg: Any, path: str, minimum: int = 0) -> int:
    value = field(msg, path)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise RosMessageError(f"field '{path}' must be an integer ≥ {minimum}, not {value!r}")
    return value


def as_bytes(value: Any, name: str = "data") -> bytes | memoryview:
    """A `uint8[]` field: base64 text (JSON), raw bytes (CBOR) or a list of ints."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return value
    if isinstance(value, str):
        try:
            return base64.b64decode(value, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise RosMessageError(f"field '{name}' is not valid base64: {exc}") from exc
    if isinstance(value, np.ndarray) and value.dtype == np.uint8:
        return value.tobytes()
    if isinstance(value, list):
        try:
            return bytes(value)
        except (TypeError, ValueError) as exc:
            raise RosMessageError(f"field '{name}' is not a list of bytes") from exc
    raise RosMessageError(f"field '{name}' must be bytes or base64 text, not {type(value).__name__}")


def stamp_to_s(stamp: Any) -> float:
    """ROS 2 `{sec, nanosec}` or ROS 1 `{secs, nsecs}` as float seconds."""
    if not isinstance(stamp, Mapping):
        raise RosMessageError("stamp must be an object")
    if "sec" in stamp:
        return number(stamp, "sec") + number(stamp, "nanosec") * 1e-9
    if "secs" in stamp:
        return number(stamp, "secs") + number(stamp, "nsecs") * 1e-9
    raise RosMessageError("stamp has neither {sec, nanosec} (ROS 2) nor {secs, nsecs} (ROS 1)")


def header_stamp_s(msg: Any) -> float:
    return stamp_to_s(field(msg, "header.stamp"))


def ros_stamp(t_s: float, ros_version: int) -> dict:
    sec = math.floor(t_s)
    nsec = min(int(round((t_s - sec) * 1e9)), 999_999_999)
    return {"sec": sec, "nanosec": nsec} if ros_version == 2 else {"secs": sec, "nsecs": nsec}


# ---- images ------------------------------------------------------------------------------------

# encoding → (numpy dtype without byte order, channels)
IMAGE_ENCODINGS = {
    "16UC1": ("u2", 1), "mono16": ("u2", 1), "32FC1": ("f4", 1),
    "mono8": ("u1", 1), "8UC1": ("u1", 1),
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "8UC3": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4),
}


def image_array(msg: Mapping[str, Any]) -> np.ndarray:
    """A `sensor_msgs/Image` as (H, W) or (H, W, C) in native byte order, honouring step and endianness."""
    encoding = field(msg, "encoding")
    if encoding not in IMAGE_ENCODINGS:
        raise RosMessageError(f"unsupported image encoding {encoding!r} (know {sorted(IMAGE_ENCODINGS)})")
    kind, channels = IMAGE_ENCODINGS[encoding]
    height, width, step = integer(msg, "height", 1), integer(msg, "width", 1), integer(msg, "step", 1)
    bigendian = bool(msg.get("is_bigendian", 0))
    dtype = np.dtype(kind).newbyteorder(">" if bigendian else "<")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise RosMessageError(f"image step {step} is shorter than a {width}-pixel {encoding} row ({row_bytes} bytes)")
    data = as_bytes(field(msg, "data"))
    if len(data) != step * height:
        raise RosMessageError(f"image data has {len(data)} bytes, expected step × height = {step} × {height} = {step * height}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)  # (H, step) uint8, no copy
    if step != row_bytes:
        rows = np.ascontiguousarray(rows[:, :row_bytes])  # drop row padding
    pixels = rows.view(dtype).reshape((height, width, channels) if channels > 1 else (height, width))
    return pixels.astype(dtype.newbyteorder("="), copy=False)  # byte-swaps only when big-endian


def depth_from_image(msg: Mapping[str, Any]) -> tuple[np.ndarray, float]:
    """(depth (H, W) uint16 or float32, metres per unit) from a 16UC1 (mm) or 32FC1 (m) image."""
    encoding = field(msg, "encoding")
    if encoding not in ("16UC1", "mono16", "32FC1"):
        raise RosMessageError(f"depth image must be 16UC1 or 32FC1, not {encoding!r}")
    depth = image_array(msg)
    return depth, (1.0 if depth.dtype == np.float32 else 0.001)


def color_from_image(msg: Mapping[str, Any]) -> tuple[np.ndarray, str]:
    """(colour (H, W, 3) uint8, "rgb" | "bgr") from an rgb8/bgr8/rgba8/bgra8/mono8 image."""
    encoding = field(msg, "encoding")
    pixels = image_array(msg)
    if pixels.dtype != np.uint8:
        raise RosMessageError(f"colour image must have 8-bit channels, not {encoding!r}")
    if pixels.ndim == 2:
        return np.repeat(pixels[:, :, None], 3, axis=2), "rgb"
    if pixels.shape[2] == 4:
        pixels = np.ascontiguousarray(pixels[:, :, :3])
    return pixels, ("bgr" if encoding.startswith("bgr") or encoding == "8UC3" else "rgb")


def color_from_compressed(msg: Mapping[str, Any]) -> tuple[np.ndarray, str]:
    """(colour (H, W, 3) uint8, "bgr") from a `sensor_msgs/CompressedImage` (JPEG or PNG)."""
    data = as_bytes(field(msg, "data"))
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise RosMessageError(f"compressed image ({msg.get('format', '?')}, {len(data)} bytes) could not be decoded")
    return image, "bgr"


def camera_from_info(msg: Mapping[str, Any]) -> PinholeCamera:
    try:
        return PinholeCamera.from_camera_info(msg)
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"bad CameraInfo: {exc}") from exc


# ---- odometry, battery, point clouds -----------------------------------------------------------

def odometry_from_msg(msg: Mapping[str, Any]) -> Odometry:
    """`nav_msgs/Odometry` (pose of the child frame in odom) → `Odometry`."""
    p = [number(msg, f"pose.pose.position.{k}") for k in "xyz"]
    q = np.array([number(msg, f"pose.pose.orientation.{k}") for k in "wxyz"])
    norm = float(np.linalg.norm(q))
    if not (np.all(np.isfinite(p)) and math.isfinite(norm) and norm > 1e-9):
        raise RosMessageError("odometry pose must be finite with a non-zero quaternion")
    T = vtf.SE3.from_rotation_and_translation(vtf.SO3(q / norm), np.array(p))
    return Odometry(
        header_stamp_s(msg), T, number(msg, "twist.twist.linear.x"), number(msg, "twist.twist.angular.z")
    )


def battery_from_msg(msg: Mapping[str, Any]) -> BatteryState:
    voltage = number(msg, "voltage")
    percentage = msg.get("percentage")
    if isinstance(percentage, (int, float)) and math.isfinite(percentage):
        # REP: 0..1. TurtleBot3's node reports 0..100; anything above 1 must be that.
        percentage = float(percentage) / 100.0 if percentage > 1.0 else float(percentage)
    else:
        percentage = None
    return BatteryState(header_stamp_s(msg), voltage, percentage)


_POINTFIELD_FLOAT32 = 7
_POINTFIELD_UINT32 = 6


def points_from_pointcloud2(msg: Mapping[str, Any], axes: str = "optical") -> PointCloudFrame:
    """`sensor_msgs/PointCloud2` with float32 x, y, z (+ packed rgb/rgba) → `PointCloudFrame`.

    axes: "optical" if the cloud's frame is a camera optical frame (depth_image_proc), "body" if it
    is x-forward/z-up (the ZED wrapper's `point_cloud/cloud_registered`).
    Non-finite points are dropped.
    """
    height, width = integer(msg, "height", 1), integer(msg, "width", 1)
    point_step, row_step = integer(msg, "point_step", 1), integer(msg, "row_step", 1)
    fields = {f.get("name"): f for f in field(msg, "fields") if isinstance(f, Mapping)}
    order = ">" if msg.get("is_bigendian", False) else "<"
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z"):
        f = fields.get(name)
        if f is None or f.get("datatype") != _POINTFIELD_FLOAT32:
            raise RosMessageError(f"point cloud needs a float32 field '{name}'")
        names.append(name), formats.append(order + "f4"), offsets.append(integer(f, "offset"))
    color = fields.get("rgb") or fields.get("rgba")
    if color is not None and color.get("datatype") in (_POINTFIELD_FLOAT32, _POINTFIELD_UINT32):
        # Packed 0x00RRGGBB whichever type it claims: read the bits as uint32.
        names.append("rgb"), formats.append(order + "u4"), offsets.append(integer(color, "offset"))
    else:
        color = None
    if max(offsets) + 4 > point_step or row_step < width * point_step:
        raise RosMessageError(f"point cloud fields do not fit point_step {point_step} / row_step {row_step}")
    data = as_bytes(field(msg, "data"))
    if len(data) != row_step * height:
        raise RosMessageError(f"point cloud data has {len(data)} bytes, expected row_step × height = {row_step * height}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, row_step)[:, : width * point_step]
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    cloud = np.ascontiguousarray(rows).view(dtype).reshape(-1)  # (H*W,) structured
    xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1).astype(np.float32)  # (N, 3)
    keep = np.all(np.isfinite(xyz), axis=1)
    xyz = xyz[keep]
    if axes == "body":
        xyz = (xyz @ R_BODY_OPTICAL.astype(np.float32))  # p_optical = R_body_opticalᵀ p_body
    colors = None
    if color is not None:
        packed = cloud["rgb"][keep].astype(np.uint32)
        colors = np.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF], axis=1).astype(np.uint8)
    return PointCloudFrame(header_stamp_s(msg), xyz, colors)


# ---- commands ----------------------------------------------------------------------------------

def twist_msg(command: VelocityCommand, stamped: bool, ros_version: int, stamp_s: float, frame_id: str = "base_link") -> dict:
    """`geometry_msgs/Twist` (or `TwistStamped`) for a body-frame velocity command."""
    twist = {
        "linear": {"x": float(command.linear_mps), "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": float(command.angular_rps)},
    }
    if not stamped:
        return twist
    header: dict[str, Any] = {"stamp": ros_stamp(stamp_s, ros_version), "frame_id": frame_id}
    if ros_version == 1:
        header["seq"] = 0
    return {"header": header, "twist": twist}


def tf_message(T_parent_child: vtf.SE3, parent: str, child: str, stamp_s: float, ros_version: int) -> dict:
    """`tf2_msgs/TFMessage` holding one `geometry_msgs/TransformStamped`: `child`'s pose in `parent`."""
    x, y, z = (float(v) for v in T_parent_child.translation())
    qw, qx, qy, qz = (float(v) for v in T_parent_child.rotation().wxyz)
    header: dict[str, Any] = {"stamp": ros_stamp(stamp_s, ros_version), "frame_id": parent}
    if ros_version == 1:
        header["seq"] = 0
    return {"transforms": [{
        "header": header, "child_frame_id": child,
        "transform": {"translation": {"x": x, "y": y, "z": z}, "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}},
    }]}


def velocity_from_twist(msg: Mapping[str, Any]) -> VelocityCommand:
    """The inverse of `twist_msg` (accepts Twist or TwistStamped); used by the test robot."""
    twist = msg["twist"] if isinstance(msg, Mapping) and "twist" in msg else msg
    return VelocityCommand(number(twist, "linear.x"), number(twist, "angular.z"))
