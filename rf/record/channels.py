"""The recording's channels and how our types become Foxglove messages (and back).

Topics (frames REP-105, the names the rosbridge link publishes: map → odom → base_link → camera_link
→ camera_optical_frame; map is the world, camera_optical_frame the OpenCV optical frame):

| topic                 | schema                        | what                                              |
|-----------------------|-------------------------------|---------------------------------------------------|
| /tf                   | foxglove.FrameTransforms      | odom→base_link per odometry sample; map→odom (the |
|                       |                               | localiser's correction) whenever it changes and   |
|                       |                               | each second; base_link→camera_link→optical        |
| /odom                 | foxglove.Odometry             | base_link in odom, body twist (m/s, rad/s)        |
| /robot/pose           | foxglove.PoseInFrame          | base_link in map as the operator saw it (corrected) |
| /camera/depth         | foxglove.CompressedImage      | 16UC1 PNG, millimetres (0 = no reading)           |
| /camera/color         | foxglove.CompressedImage      | JPEG                                              |
| /camera/calibration   | foxglove.CameraCalibration    | intrinsics of the depth image                     |
| /fusion/cloud         | foxglove.PointCloud           | fused live cloud in map, x y z f32 + r g b a u8   |
| /scene                | foxglove.SceneUpdate          | the robot twin (in base_link) and the goals       |
| /events               | foxglove.Log                  | lease, e-stop, link, collision, goal events       |
| /teleop/command       | JSON                          | every command the arbiter handed to the link, why |
| /teleop/input         | JSON                          | every drive input taken: seq, deadman, holder     |
| /recorder/stats       | JSON                          | each second: written and dropped per channel,     |
|                       |                               | queue depths, flush intervals and chunk sizes     |

One clock per field, as Foxglove and ROS bags have it: the MCAP `log_time` is when the server
received (or made) the message, its wall clock; `publish_time` and the header stamps are the
capture time in the link's clock (the robot's; the simulator's when simulated). What the server
makes itself (commands, inputs, its events) is stamped with the link's clock at that moment, so
header stamps compare across every channel, and log times do too.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import viser.transforms as vtf
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry as FoxgloveOdometry
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.timestamp_pb2 import Timestamp

from rf.camera import PinholeCamera
from rf.frames import R_BODY_OPTICAL
from rf.fusion.live_cloud import LiveCloud
from rf.links.base import LinkEvent, Odometry

TF, ODOM, ROBOT_POSE = "/tf", "/odom", "/robot/pose"
DEPTH, COLOR, CALIBRATION = "/camera/depth", "/camera/color", "/camera/calibration"
CLOUD, SCENE, EVENTS = "/fusion/cloud", "/scene", "/events"
COMMAND, INPUT, STATS = "/teleop/command", "/teleop/input", "/recorder/stats"

# REP-105 names, as the rosbridge link publishes them (map is the world frame).
WORLD, ODOM_FRAME, BASE, CAMERA_LINK, CAMERA = "map", "odom", "base_link", "camera_link", "camera_optical_frame"
LEGACY_WORLD = "world"  # recordings made before the REP-105 names
T_LINK_OPTICAL = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_matrix(R_BODY_OPTICAL), np.zeros(3))

# JSON channels: (schema name, JSON schema) — Foxglove shows them in Raw Message and Plot panels.
JSON_SCHEMAS: dict[str, tuple[str, dict]] = {
    COMMAND: ("rf.SentCommand", {
        "type": "object",
        "properties": {
            "stamp_s": {"type": "number"}, "linear_mps": {"type": "number"}, "angular_rps": {"type": "number"},
            "reason": {"type": "string"}, "seq": {"type": ["integer", "null"]},
        },
    }),
    INPUT: ("rf.DriveInput", {
        "type": "object",
        "properties": {
            "stamp_s": {"type": "number"}, "linear_mps": {"type": "number"}, "angular_rps": {"type": "number"},
            "deadman": {"type": "boolean"}, "seq": {"type": ["integer", "null"]},
            "lease_holder": {"type": ["string", "null"]},
        },
    }),
    STATS: ("rf.RecorderStats", {
        "type": "object",
        "properties": {
            "stamp_s": {"type": "number"},
            "written": {"type": "object", "additionalProperties": {"type": "integer"}},
            "dropped": {"type": "object", "additionalProperties": {"type": "integer"}},
            "queued_messages": {"type": "integer"}, "queued_frames": {"type": "integer"},
            "flushes": {"type": "integer"},
            "last_flush_interval_s": {"type": ["number", "null"]}, "max_flush_interval_s": {"type": ["number", "null"]},
            "flush_intervals_s": {"type": "array", "items": {"type": "number"},
                                  "description": "between the flushes since the last stats message"},
            "at_risk_s": {"type": "array", "items": {"type": "number"},
                          "description": "at each of those: receipt of the chunk's oldest message (not a frame) to the flush"},
            "max_at_risk_s": {"type": ["number", "null"], "description": "most receipt time a kill would have lost: "
                              "at a flush, from its chunk's oldest message (not a frame) to the flush"},
            "max_frame_at_risk_s": {"type": ["number", "null"], "description": "the same for frames"},
            "last_chunk_bytes": {"type": ["integer", "null"]}, "max_chunk_bytes": {"type": ["integer", "null"]},
        },
    }),
}

LOG_LEVELS = {"estop": Log.Level.WARNING, "collision": Log.Level.WARNING, "link": Log.Level.WARNING,
              "study_refused": Log.Level.WARNING, "estop_driveby": Log.Level.WARNING, "recorder_failed": Log.Level.ERROR}


def stamp_ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def stamp(t_s: float) -> Timestamp:
    ts = Timestamp()
    ts.FromNanoseconds(stamp_ns(t_s))
    return ts


def _pose(T: vtf.SE3) -> Pose:
    pose = Pose()
    x, y, z = (float(v) for v in T.translation())
    w, qx, qy, qz = (float(v) for v in T.rotation().wxyz)
    pose.position.x, pose.position.y, pose.position.z = x, y, z
    pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = w, qx, qy, qz
    return pose


def _se3(q, p) -> vtf.SE3:
    """From a protobuf quaternion (w, x, y, z) and vector (x, y, z)."""
    return vtf.SE3.from_rotation_and_translation(vtf.SO3(np.array([q.w, q.x, q.y, q.z])), np.array([p.x, p.y, p.z]))


def se3_of(pose: Pose) -> vtf.SE3:
    return _se3(pose.orientation, pose.position)


def transform_of(tf: FrameTransform) -> vtf.SE3:
    """`T_parent_child` of one recorded transform."""
    return _se3(tf.rotation, tf.translation)


def world_odom_of(transforms: FrameTransforms) -> vtf.SE3 | None:
    """`T_world_odom` (map → odom) from one recorded `/tf` message, if it carries that pair."""
    return next((transform_of(t) for t in transforms.transforms
                 if t.child_frame_id == ODOM_FRAME and t.parent_frame_id in (WORLD, LEGACY_WORLD)), None)


def _transform(t_s: float, parent: str, child: str, T_parent_child: vtf.SE3) -> FrameTransform:
    tf = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    tf.timestamp.CopyFrom(stamp(t_s))
    pose = _pose(T_parent_child)
    tf.translation.x, tf.translation.y, tf.translation.z = pose.position.x, pose.position.y, pose.position.z
    tf.rotation.CopyFrom(pose.orientation)
    return tf


def odom_transform(odom: Odometry) -> FrameTransforms:
    """odom → base_link at the odometry's stamp."""
    return FrameTransforms(transforms=[_transform(odom.stamp_s, ODOM_FRAME, BASE, odom.T_odom_base)])


def fixed_transforms(t_s: float, T_world_odom: vtf.SE3, T_base_camera: vtf.SE3) -> FrameTransforms:
    """map → odom (the localiser's correction in force at `t_s`) and the camera mount, base_link →
    camera_link (body axes) → camera_optical_frame (`T_base_camera` is the optical frame's)."""
    return FrameTransforms(transforms=[
        _transform(t_s, WORLD, ODOM_FRAME, T_world_odom),
        _transform(t_s, BASE, CAMERA_LINK, T_base_camera @ T_LINK_OPTICAL.inverse()),
        _transform(t_s, CAMERA_LINK, CAMERA, T_LINK_OPTICAL),
    ])


def odometry(odom: Odometry) -> FoxgloveOdometry:
    msg = FoxgloveOdometry(frame_id=ODOM_FRAME, body_frame_id=BASE)
    msg.timestamp.CopyFrom(stamp(odom.stamp_s))
    msg.pose.CopyFrom(_pose(odom.T_odom_base))
    msg.linear_velocity.x = odom.linear_mps
    msg.angular_velocity.z = odom.angular_rps
    return msg


def odometry_of(msg: FoxgloveOdometry) -> Odometry:
    return Odometry(
        msg.timestamp.ToNanoseconds() * 1e-9, se3_of(msg.pose), msg.linear_velocity.x, msg.angular_velocity.z
    )


def pose_in_world(t_s: float, T_world_base: vtf.SE3) -> PoseInFrame:
    msg = PoseInFrame(frame_id=WORLD)
    msg.timestamp.CopyFrom(stamp(t_s))
    msg.pose.CopyFrom(_pose(T_world_base))
    return msg


def depth_png(t_s: float, depth: np.ndarray, depth_scale_m: float) -> CompressedImage:
    """(H, W) depth (uint16 × scale or float32 metres) → 16UC1 PNG in millimetres (0 = no reading)."""
    metres = depth.astype(np.float32) * np.float32(depth_scale_m) if depth.dtype != np.float32 else depth
    mm = np.where(np.isfinite(metres) & (metres > 0), np.rint(metres * 1000.0), 0.0)
    ok, png = cv2.imencode(".png", np.clip(mm, 0, 65535).astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("depth image could not be encoded as PNG")
    return _compressed(t_s, "png", png)


def _compressed(t_s: float, image_format: str, data: np.ndarray) -> CompressedImage:
    """A foxglove CompressedImage of the camera, stamped `t_s`, holding the encoded bytes `data`."""
    msg = CompressedImage(frame_id=CAMERA, format=image_format, data=data.tobytes())
    msg.timestamp.CopyFrom(stamp(t_s))
    return msg


def depth_of(msg: CompressedImage) -> np.ndarray:
    """(H, W) uint16 millimetres."""
    depth = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if depth is None or depth.dtype != np.uint16 or depth.ndim != 2:
        raise ValueError(f"{DEPTH} at {msg.timestamp.ToNanoseconds()} ns is not a 16-bit single-channel PNG")
    return depth


def color_jpeg(t_s: float, color: np.ndarray, color_order: str, quality: int) -> CompressedImage:
    bgr = color[..., ::-1] if color_order == "rgb" else color
    ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("colour image could not be encoded as JPEG")
    return _compressed(t_s, "jpeg", jpg)


def color_of(msg: CompressedImage) -> np.ndarray:
    """(h, w, 3) uint8 RGB."""
    bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{COLOR} at {msg.timestamp.ToNanoseconds()} ns is not a JPEG")
    return np.ascontiguousarray(bgr[..., ::-1])


def calibration(t_s: float, camera: PinholeCamera) -> CameraCalibration:
    msg = CameraCalibration(frame_id=CAMERA, width=camera.width, height=camera.height, distortion_model="plumb_bob")
    msg.timestamp.CopyFrom(stamp(t_s))
    msg.D.extend([0.0] * 5)
    msg.K.extend(camera.K.reshape(-1).tolist())
    msg.R.extend(np.eye(3).reshape(-1).tolist())
    msg.P.extend(np.hstack([camera.K, np.zeros((3, 1))]).reshape(-1).tolist())
    return msg


def camera_of(msg: CameraCalibration) -> PinholeCamera:
    return PinholeCamera.from_K(np.asarray(msg.K, dtype=np.float64).reshape(3, 3), msg.width, msg.height)


_CLOUD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")])


def point_cloud(cloud: LiveCloud) -> PointCloud:
    packed = np.empty(len(cloud), _CLOUD_DTYPE)
    for i, axis in enumerate("xyz"):
        packed[axis] = cloud.points_world[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        packed[channel] = cloud.colors[:, i]
    packed["alpha"] = 255
    msg = PointCloud(frame_id=WORLD, point_stride=_CLOUD_DTYPE.itemsize, data=packed.tobytes())
    msg.timestamp.CopyFrom(stamp(cloud.stamp_s))
    msg.pose.orientation.w = 1.0
    for name in _CLOUD_DTYPE.names:
        numeric = PackedElementField.FLOAT32 if name in "xyz" else PackedElementField.UINT8
        msg.fields.append(PackedElementField(name=name, offset=_CLOUD_DTYPE.fields[name][1], type=numeric))
    return msg


def cloud_size(msg: PointCloud) -> int:
    return len(msg.data) // msg.point_stride if msg.point_stride else 0


def event_log(event: LinkEvent, t_s: float | None = None) -> Log:
    """An event as a Foxglove log line stamped `t_s` (the link's clock; None: the event's own
    stamp): `name` is the kind, the message the text plus its data (JSON)."""
    text = event.message if not event.data else f"{event.message} {json.dumps(event.data, default=str)}"
    level = LOG_LEVELS.get(event.kind, Log.Level.INFO)
    if event.kind == "link" and event.data.get("state") == "connected":
        level = Log.Level.INFO  # a link coming up is news, not a warning
    msg = Log(level=level, message=text, name=event.kind)
    msg.timestamp.CopyFrom(stamp(event.stamp_s if t_s is None else t_s))
    return msg


def scene_update(t_s: float, goals: list[tuple[str, float, float, bool]], goal_radius_m: float) -> SceneUpdate:
    """The Burger twin (a 0.14 × 0.178 × 0.192 m box in base_link) and each goal (reached: green)."""
    update = SceneUpdate()
    twin = SceneEntity(frame_id=BASE, id="twin", frame_locked=True)
    twin.timestamp.CopyFrom(stamp(t_s))
    body = CubePrimitive(color=Color(r=0.2, g=0.2, b=0.22, a=1.0))
    body.pose.position.x, body.pose.position.z, body.pose.orientation.w = -0.032, 0.096, 1.0
    body.size.x, body.size.y, body.size.z = 0.14, 0.178, 0.192
    twin.cubes.append(body)
    update.entities.append(twin)
    for name, x_m, y_m, reached in goals:
        goal = SceneEntity(frame_id=WORLD, id=f"goal/{name}")
        goal.timestamp.CopyFrom(stamp(t_s))
        marker = CylinderPrimitive(
            bottom_scale=1.0, top_scale=1.0,
            color=Color(r=0.2, g=0.8, b=0.3, a=0.6) if reached else Color(r=1.0, g=0.6, b=0.1, a=0.6),
        )
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = x_m, y_m, 0.01
        marker.pose.orientation.w = 1.0
        marker.size.x = marker.size.y = 2 * goal_radius_m
        marker.size.z = 0.02
        goal.cylinders.append(marker)
        update.entities.append(goal)
    return update
