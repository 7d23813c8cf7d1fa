"""A rosbridge v2 server that plays a TurtleBot3 with a depth camera (test peer, not product code).

Speaks the rosbridge protocol over websockets: advertise / unadvertise / publish / subscribe
(throttle_rate, queue_length, compression none|cbor) / unsubscribe / call_service, with `status`
messages for errors. It integrates the commanded velocity into odometry (30 Hz), publishes a
battery state, and a camera: by default a synthetic one looking at a wall 1 m ahead, with
`--depth-source redwood --fixtures DIR` the real Redwood RGB-D frames (alternating 0 and 1, cropped
to 16:9 and scaled to --width x --height: depth bilinear except at holes, which stay holes). Depth
as a 16UC1 (or --depth-encoding 32FC1) Image (rows padded, so `step` matters) and as image_transport's
`<depth>/compressedDepth` (--depth-codec png | rvl, written as compressed_depth_image_transport
does), colour as rgb8 Image or JPEG CompressedImage, CameraInfo — or a PointCloud2. Real-data
frames are encoded once at start, so the peer's CPU does not limit a benchmark's rate.
With `--stereo` it publishes instead what a ZED Mini sends for the paper's stereo stream: a
rectified left/right pair of a textured plane `--stereo-depth-m` ahead (63 mm baseline, both
images with the same stamp, JPEG on the ZED wrapper's `.../image_rect_color/compressed` topics)
and the pair's CameraInfo (the right's P[0, 3] = −fx · baseline).

With `--tf-static` it publishes, latched (to each new subscriber), a TurtleBot3-with-ZED-Mini static
TF tree on `/tf_static` ending in `--camera-frame` (the frame every camera message is stamped
with); `/rosapi/topics` lists its topics.

Side channel for tests, over the same protocol:
- service `/fake_robot/get_cmd_log` → `{"commands": [{"t", "linear", "angular"}, ...]}`: every
  command this process received on cmd_vel, in order;
- service `/fake_robot/get_subscribe_log` → `{"subscribes": [{"t", "topic", "throttle_rate"}, ...]}`:
  every subscribe request, in order (back-pressure re-subscribes at a new throttle_rate);
- service `/fake_robot/get_tf_log` → `{"transforms": [{"t", "stamp_s", "parent", "child", "xyz",
  "xyzw"}, ...]}`: every transform published to it on `/tf` (checked as a TFMessage), in order;
- publish `{"data": KIND}` on `/fake_robot/inject` → the server sends a malformed frame of that
  KIND to every other client (invalid_json, unknown_op, wrong_types, bad_image, garbage_binary,
  oversized, unsubscribed_topic).

Run:  python -m tests.peers.rosbridge_server --port 9090   (prints "LISTENING <port>")
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import collections
import json
import math
import time
from typing import Any

import cbor2
import cv2
import numpy as np
import websockets
from websockets.asyncio.server import ServerConnection, serve

from rf.camera import PinholeCamera
from rf.fusion.stereo import ZED_MINI_BASELINE_M, StereoCamera
from rf.links import compressed_depth
from rf.links import ros_messages as rm
from rf.links.rosbridge_stereo import RosbridgeStereoConfig

MAX_LINEAR_MPS = 0.22
MAX_ANGULAR_RPS = 2.84
INJECT_TOPIC = "/fake_robot/inject"
CMD_LOG_SERVICE = "/fake_robot/get_cmd_log"
TF_LOG_SERVICE = "/fake_robot/get_tf_log"
SUBSCRIBE_LOG_SERVICE = "/fake_robot/get_subscribe_log"
DEPTH_TOPIC = "/camera/depth/image"
COMPRESSED_DEPTH_TOPIC = DEPTH_TOPIC + "/compressedDepth"
REPUBLISHED_DEPTH_TOPIC = "/camera/depth/republished"  # compressedDepth under a name of its own
STEREO = RosbridgeStereoConfig()  # the ZED wrapper's topic names


def to_json(value: Any) -> Any:
    """rosbridge's JSON conventions: uint8[] as base64 text, numeric arrays as lists."""
    if isinstance(value, dict):
        return {k: to_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [to_json(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def to_cbor(value: Any) -> Any:
    """rosbridge's CBOR conventions: uint8[] as byte strings, float64[] as typed-array tag 86."""
    if isinstance(value, dict):
        return {k: to_cbor(v) for k, v in value.items()}
    if isinstance(value, list):
        return [to_cbor(v) for v in value]
    if isinstance(value, np.ndarray):
        return cbor2.CBORTag(86, value.astype("<f8").tobytes())
    return value


def encode(message: dict, compression: str) -> str | bytes:
    if compression == "cbor":
        return cbor2.dumps(to_cbor(message))
    return json.dumps(to_json(message))


class Subscription:
    """One client's subscription: latest-wins queue of `queue_length`, spaced by `throttle_rate`."""

    def __init__(self, ws: ServerConnection, topic: str, compression: str, throttle_ms: int, queue_length: int) -> None:
        self.ws, self.topic, self.compression = ws, topic, compression
        self.throttle_s = throttle_ms / 1000.0
        self.queue: collections.deque = collections.deque(maxlen=max(1, queue_length))
        self.last_sent = 0.0
        self.wake = asyncio.Event()
        self.task = asyncio.create_task(self._run())

    def offer(self, message: dict) -> None:
        self.queue.append(message)
        self.wake.set()

    async def _run(self) -> None:
        try:
            while True:
                await self.wake.wait()
                self.wake.clear()
                while self.queue:
                    wait = self.last_sent + self.throttle_s - time.monotonic()
                    if wait > 0:
                        await asyncio.sleep(wait)
                    message = self.queue.popleft()
                    # Stamped before the send, as rosbridge_library's MessageHandler.handle_message
                    # does: throttle_rate spaces the starts of publishes, not the gaps between them.
                    self.last_sent = time.monotonic()
                    await self.ws.send(encode({"op": "publish", "topic": self.topic, "msg": message}, self.compression))
        except websockets.exceptions.ConnectionClosed:
            pass


def redwood_frames(fixtures: str, width: int, height: int) -> tuple[list[np.ndarray], list[np.ndarray], float, float, float]:
    """The two Redwood frames as ([depth (H, W) uint16 mm], [colour (H, W, 3) uint8 BGR], fx, cx, cy):
    640x480 cropped to its middle 640x360, then scaled to width x height."""
    root = f"{fixtures}/rgbd/redwood"
    depths, colors = [], []
    for i in (0, 1):
        depth = cv2.imread(f"{root}/depth/{i:05d}.png", cv2.IMREAD_UNCHANGED)[60:420]
        color = cv2.imread(f"{root}/color/{i:05d}.jpg", cv2.IMREAD_COLOR)[60:420]
        if depth is None or color is None:
            raise SystemExit(f"Redwood frames not found under {root}")
        scaled = cv2.resize(depth, (width, height), interpolation=cv2.INTER_LINEAR)
        scaled[cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST) == 0] = 0  # holes stay holes
        depths.append(scaled)
        colors.append(cv2.resize(color, (width, height), interpolation=cv2.INTER_AREA))
    s = width / 640.0  # fx = fy = 525, cx = 319.5, cy = 239.5 at 640x480 (camera_primesense.json)
    return depths, colors, 525.0 * s, (319.5 + 0.5) * s - 0.5, (239.5 - 60 + 0.5) * height / 360.0 - 0.5


class FakeTurtlebot:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.v = args.ros_version
        self.x = self.y = self.yaw = 0.0
        self.cmd = (0.0, 0.0)
        self.cmd_log: list[dict] = []
        self.tf_log: list[dict] = []
        self.subscribe_log: list[dict] = []
        cmd_name = "TwistStamped" if args.stamped else "Twist"
        self.types = {
            "/cmd_vel": self.t("geometry_msgs", cmd_name),
            "/odom": self.t("nav_msgs", "Odometry"),
            "/battery_state": self.t("sensor_msgs", "BatteryState"),
            DEPTH_TOPIC: self.t("sensor_msgs", "Image"),
            COMPRESSED_DEPTH_TOPIC: self.t("sensor_msgs", "CompressedImage"),
            REPUBLISHED_DEPTH_TOPIC: self.t("sensor_msgs", "CompressedImage"),
            "/camera/depth/camera_info": self.t("sensor_msgs", "CameraInfo"),
            "/camera/color/image": self.t("sensor_msgs", "Image"),
            "/camera/color/image/compressed": self.t("sensor_msgs", "CompressedImage"),
            "/camera/points": self.t("sensor_msgs", "PointCloud2"),
            "/tf_static": self.t("tf2_msgs", "TFMessage"),
            "/tf": self.t("tf2_msgs", "TFMessage"),
            INJECT_TOPIC: self.t("std_msgs", "String"),
            STEREO.left_topic: self.t("sensor_msgs", "CompressedImage"),
            STEREO.right_topic: self.t("sensor_msgs", "CompressedImage"),
            STEREO.left_info_topic: self.t("sensor_msgs", "CameraInfo"),
            STEREO.right_info_topic: self.t("sensor_msgs", "CameraInfo"),
        }
        self.clients: dict[ServerConnection, dict[str, Subscription]] = {}
        self.advertised: dict[ServerConnection, set[str]] = {}
        w, h = args.width, args.height
        self.fx = w / (2 * math.tan(math.radians(42.5)))
        u = np.arange(w)[None, :].repeat(h, 0)
        v = np.arange(h)[:, None].repeat(w, 1)
        self.rgb = np.stack([u * 255 // max(w - 1, 1), v * 255 // max(h - 1, 1), np.full_like(u, 128)], axis=2).astype(np.uint8)
        self.cx, self.cy = (w - 1) / 2, (h - 1) / 2
        wall = np.full((h, w), 1000, dtype=np.uint16)  # a wall 1 m ahead
        self.depths, self.colors_bgr = [wall], [self.rgb[:, :, ::-1]]
        if args.depth_source == "redwood":
            self.depths, self.colors_bgr, self.fx, self.cx, self.cy = redwood_frames(args.fixtures, w, h)
        if args.depth_encoding == "32FC1":
            self.depths = [np.where(d > 0, d.astype(np.float32) / 1000.0, np.nan).astype(np.float32) for d in self.depths]
        # What goes on the wire, encoded once (the robot's encoding cost is not the server's).
        self.compressed = [compressed_depth.encode(d, args.depth_codec) for d in self.depths]
        self.jpegs = [cv2.imencode(".jpg", c, [cv2.IMWRITE_JPEG_QUALITY, args.jpeg_quality])[1].tobytes() for c in self.colors_bgr]
        self.frame_index = 0
        self.stereo_camera = StereoCamera(PinholeCamera(self.fx, self.fx, (w - 1) / 2, (h - 1) / 2, w, h), ZED_MINI_BASELINE_M, (w - 1) / 2)
        self.stereo_jpegs = self.stereo_pair(args.stereo_depth_m) if args.stereo else None

    def t(self, package: str, name: str) -> str:
        return f"{package}/msg/{name}" if self.v == 2 else f"{package}/{name}"

    def type_matches(self, topic: str, requested: str) -> bool:
        actual = self.types.get(topic)
        if actual is None:
            return False
        if self.v == 2:  # ROS 2 rosbridge takes pkg/msg/Type and pkg/Type
            return requested in (actual, actual.replace("/msg/", "/"))
        return requested == actual

    def header(self, stamp_s: float, frame_id: str) -> dict:
        header = {"stamp": rm.ros_stamp(stamp_s, self.v), "frame_id": frame_id}
        if self.v == 1:
            header["seq"] = 0
        return header

    # ---- protocol ------------------------------------------------------------------------------
    async def handle(self, ws: ServerConnection) -> None:
        self.clients[ws] = {}
        self.advertised[ws] = set()
        try:
            async for frame in ws:
                try:
                    message = json.loads(frame) if isinstance(frame, str) else rm.decode_cbor(frame)
                except (json.JSONDecodeError, rm.RosMessageError) as exc:
                    await self.status(ws, "error", f"invalid frame: {exc}")
                    continue
                if not isinstance(message, dict) or not isinstance(message.get("op"), str):
                    await self.status(ws, "error", "frame is not an object with a string 'op'")
                    continue
                try:
                    await self.operation(ws, message)
                except (KeyError, TypeError, ValueError, rm.RosMessageError) as exc:
                    await self.status(ws, "error", f"{message.get('op')}: {exc!r}", message.get("id"))
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            for sub in self.clients.pop(ws, {}).values():
                sub.task.cancel()
            self.advertised.pop(ws, None)

    async def status(self, ws: ServerConnection, level: str, text: str, op_id: Any = None) -> None:
        message = {"op": "status", "level": level, "msg": text}
        if op_id is not None:
            message["id"] = op_id
        try:
            await ws.send(json.dumps(message))
        except websockets.exceptions.ConnectionClosed:
            pass

    async def operation(self, ws: ServerConnection, m: dict) -> None:
        op = m["op"]
        if op == "advertise":
            topic, type_name = m["topic"], m["type"]
            if not isinstance(topic, str) or not isinstance(type_name, str):
                raise TypeError("topic and type must be strings")
            if not self.type_matches(topic, type_name):
                await self.status(ws, "error", f"advertise {topic}: type {type_name} does not match {self.types.get(topic)}", m.get("id"))
                return
            self.advertised[ws].add(topic)
        elif op == "unadvertise":
            self.advertised[ws].discard(m["topic"])
        elif op == "publish":
            await self.on_publish(ws, m["topic"], m["msg"])
        elif op == "subscribe":
            topic = m["topic"]
            if not isinstance(topic, str) or topic not in self.types:
                await self.status(ws, "error", f"subscribe: no topic {topic!r}", m.get("id"))
                return
            if "type" in m and not self.type_matches(topic, m["type"]):
                await self.status(ws, "error", f"subscribe {topic}: type {m['type']} does not match {self.types[topic]}", m.get("id"))
                return
            compression = m.get("compression", "none")
            if compression not in ("none", "cbor"):
                await self.status(ws, "warning", f"compression {compression!r} not supported, sending JSON", m.get("id"))
                compression = "none"
            throttle, queue = int(m.get("throttle_rate", 0)), int(m.get("queue_length", 0))
            self.subscribe_log.append({"t": time.time(), "topic": topic, "throttle_rate": throttle})
            old = self.clients[ws].pop(topic, None)
            if old is not None:
                old.task.cancel()
            self.clients[ws][topic] = Subscription(ws, topic, compression, throttle, queue)
            if topic == "/tf_static" and self.args.tf_static:  # transient-local: every subscriber gets it
                self.clients[ws][topic].offer(self.tf_static_msg())
        elif op == "unsubscribe":
            sub = self.clients[ws].pop(m["topic"], None)
            if sub is not None:
                sub.task.cancel()
        elif op == "call_service":
            await self.on_call(ws, m)
        else:
            await self.status(ws, "error", f"unknown operation {op!r}", m.get("id"))

    async def on_publish(self, ws: ServerConnection, topic: str, msg: Any) -> None:
        if topic == INJECT_TOPIC:
            await self.inject(ws, str(msg["data"]))
            return
        if topic not in ("/cmd_vel", "/tf"):
            await self.status(ws, "error", f"publish: this robot does not listen on {topic!r}")
            return
        if topic not in self.advertised[ws]:
            await self.status(ws, "error", f"publish {topic}: not advertised by this client")
            return
        if topic == "/tf":
            self.tf_log.extend(self.transforms(msg))
            return
        if self.args.stamped and "header" not in msg:
            raise rm.RosMessageError("TwistStamped needs a header")
        command = rm.velocity_from_twist(msg)
        if not (math.isfinite(command.linear_mps) and math.isfinite(command.angular_rps)):
            raise rm.RosMessageError("velocity must be finite")
        self.cmd = (command.linear_mps, command.angular_rps)
        self.cmd_log.append({"t": time.time(), "linear": command.linear_mps, "angular": command.angular_rps})

    def transforms(self, msg: Any) -> list[dict]:
        """The TransformStamped entries of a TFMessage, RosMessageError when it is not one."""
        out = []
        for t in rm.field(msg, "transforms"):
            q = [rm.number(t, f"transform.rotation.{k}") for k in "xyzw"]
            if abs(math.hypot(*q) - 1.0) > 1e-6:
                raise rm.RosMessageError(f"rotation {q} is not a unit quaternion")
            out.append({"t": time.time(), "stamp_s": rm.header_stamp_s(t), "parent": str(rm.field(t, "header.frame_id")),
                        "child": str(rm.field(t, "child_frame_id")),
                        "xyz": [rm.number(t, f"transform.translation.{k}") for k in "xyz"], "xyzw": q})
        return out

    async def on_call(self, ws: ServerConnection, m: dict) -> None:
        service, args = m["service"], m.get("args") or {}
        response: dict[str, Any] = {"op": "service_response", "service": service}
        if "id" in m:
            response["id"] = m["id"]
        if service == "/rosapi/topic_type" and self.args.rosapi:
            response.update(result=True, values={"type": self.types.get(args.get("topic"), "")})
        elif service == "/rosapi/topics" and self.args.rosapi:
            response.update(result=True, values={"topics": list(self.types), "types": list(self.types.values())})
        elif service == CMD_LOG_SERVICE:
            response.update(result=True, values={"commands": self.cmd_log})
        elif service == SUBSCRIBE_LOG_SERVICE:
            response.update(result=True, values={"subscribes": self.subscribe_log})
        elif service == TF_LOG_SERVICE:
            response.update(result=True, values={"transforms": self.tf_log})
        else:
            response.update(result=False, values=f"service {service} does not exist")
        await ws.send(json.dumps(response))

    async def inject(self, sender: ServerConnection, kind: str) -> None:
        frames: dict[str, str | bytes] = {
            "invalid_json": '{"op": "publish", "topic": "/odom", "msg": {',
            "unknown_op": json.dumps({"op": "teleport", "where": "moon"}),
            "wrong_types": json.dumps({"op": "publish", "topic": "/odom", "msg": {"header": "yesterday", "pose": [1, 2]}}),
            "garbage_binary": b"\xff\xfe\x00garbage",
            "unsubscribed_topic": json.dumps({"op": "publish", "topic": "/secret", "msg": {}}),
            "oversized": json.dumps({"op": "publish", "topic": "/odom", "msg": {"pad": "x" * (2 * 1024 * 1024)}}),
        }
        if kind == "bad_image":
            msg = self.depth_msg(time.time())
            msg["data"] = msg["data"][:-10]
            for ws in list(self.clients):
                if ws is not sender and DEPTH_TOPIC in self.clients[ws]:
                    await ws.send(json.dumps(to_json({"op": "publish", "topic": DEPTH_TOPIC, "msg": msg})))
            return
        if kind == "bad_compressed_depth":  # an RVL or PNG payload cut short
            msg = self.compressed_depth_msg(time.time())
            msg["data"] = msg["data"][: len(msg["data"]) // 2]
            for ws in list(self.clients):
                if ws is not sender and COMPRESSED_DEPTH_TOPIC in self.clients[ws]:
                    await ws.send(json.dumps(to_json({"op": "publish", "topic": COMPRESSED_DEPTH_TOPIC, "msg": msg})))
            return
        frame = frames[kind]
        for ws in list(self.clients):
            if ws is not sender:
                try:
                    await ws.send(frame)
                except websockets.exceptions.ConnectionClosed:
                    pass

    # ---- the robot -----------------------------------------------------------------------------
    def publish(self, topic: str, msg: dict) -> None:
        for subs in self.clients.values():
            sub = subs.get(topic)
            if sub is not None:
                sub.offer(msg)

    def odom_msg(self, stamp_s: float) -> dict:
        v, w = self.cmd
        return {
            "header": self.header(stamp_s, "odom"),
            "child_frame_id": "base_footprint",
            "pose": {
                "pose": {
                    "position": {"x": self.x, "y": self.y, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(self.yaw / 2), "w": math.cos(self.yaw / 2)},
                },
                "covariance": np.zeros(36),
            },
            "twist": {"twist": {"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": w}}, "covariance": np.zeros(36)},
        }

    def subscribed(self, topic: str) -> bool:
        return any(topic in subs for subs in self.clients.values())

    def depth_msg(self, stamp_s: float) -> dict:
        w, h, pad = self.args.width, self.args.height, 4
        depth = self.depths[self.frame_index]
        depth = depth.astype(depth.dtype.newbyteorder(">" if self.args.bigendian else "<"))
        row_bytes = w * depth.itemsize
        rows = np.zeros((h, row_bytes + pad), dtype=np.uint8)
        rows[:, :row_bytes] = depth.view(np.uint8).reshape(h, row_bytes)
        return {
            "header": self.header(stamp_s, self.args.camera_frame),
            "height": h, "width": w, "encoding": self.args.depth_encoding, "is_bigendian": int(self.args.bigendian),
            "step": row_bytes + pad, "data": rows.tobytes(),
        }

    def compressed_depth_msg(self, stamp_s: float) -> dict:
        format_field, data = self.compressed[self.frame_index]
        return {"header": self.header(stamp_s, self.args.camera_frame), "format": format_field, "data": data}

    def tf_static_msg(self) -> dict:
        """base_footprint → base_link → zed_camera_link → zed_left_camera_frame → the camera frame
        (ZED Mini: left sensor 31.5 mm left of centre), in the shape robot_state_publisher sends."""
        chain = [  # parent, child, (x, y, z) m, (x, y, z, w) rotation
            ("base_footprint", "base_link", (0.0, 0.0, 0.010), (0.0, 0.0, 0.0, 1.0)),
            ("base_link", "zed_camera_link", (0.064, 0.0, 0.150), (0.0, 0.0, 0.0, 1.0)),
            ("zed_camera_link", "zed_left_camera_frame", (0.0, 0.0315, 0.0), (0.0, 0.0, 0.0, 1.0)),
            ("zed_left_camera_frame", self.args.camera_frame, (0.0, 0.0, 0.0), (-0.5, 0.5, -0.5, 0.5)),
        ]
        return {"transforms": [
            {"header": self.header(0.0, parent), "child_frame_id": child,
             "transform": {"translation": dict(zip("xyz", t)), "rotation": dict(zip("xyzw", q))}}
            for parent, child, t, q in chain
        ]}  # fmt: skip

    def camera_info_msg(self, stamp_s: float) -> dict:
        w, h = self.args.width, self.args.height
        k = np.array([self.fx, 0, self.cx, 0, self.fx, self.cy, 0, 0, 1], dtype=np.float64)
        keys = ("k", "d", "r", "p") if self.v == 2 else ("K", "D", "R", "P")
        p = np.array([self.fx, 0, self.cx, 0, 0, self.fx, self.cy, 0, 0, 0, 1, 0], dtype=np.float64)
        return {
            "header": self.header(stamp_s, self.args.camera_frame), "height": h, "width": w,
            "distortion_model": "plumb_bob", keys[0]: k, keys[1]: np.zeros(5), keys[2]: np.eye(3).reshape(-1), keys[3]: p,
        }

    def color_msgs(self, stamp_s: float) -> list[tuple[str, dict]]:
        header = self.header(stamp_s, self.args.camera_frame)
        if self.args.color == "rgb8":
            rgb = np.ascontiguousarray(self.colors_bgr[self.frame_index][:, :, ::-1])
            h, w, _ = rgb.shape
            image = {"header": header, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0, "step": w * 3, "data": rgb.tobytes()}
            return [("/camera/color/image", image)]
        if self.args.color == "jpeg":
            return [("/camera/color/image/compressed", {"header": header, "format": "jpeg", "data": self.jpegs[self.frame_index]})]
        return []

    def stereo_pair(self, depth_m: float) -> tuple[bytes, bytes]:
        """JPEG (left, right) of a plane `depth_m` ahead covered in 3-px random blocks (slightly
        blurred, like optics): the right image is the left shifted by the plane's disparity."""
        w, h = self.args.width, self.args.height
        d = self.stereo_camera.disparity_px(depth_m)
        rng = np.random.default_rng(7)
        blocks = rng.integers(30, 226, (h // 3 + 2, (w + int(math.ceil(d))) // 3 + 3)).astype(np.float32)
        texture = cv2.GaussianBlur(cv2.resize(blocks, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST), (0, 0), 0.7)
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        images = []
        for shift in (0.0, d):  # left pixel u sees texture column u; right pixel u sees left pixel u + d's
            grey = cv2.remap(texture, u + np.float32(shift), v, cv2.INTER_LINEAR)
            bgr = np.stack([grey, 0.8 * grey + 20, 0.6 * grey + 40], axis=2).clip(0, 255).astype(np.uint8)
            images.append(cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
        return images[0], images[1]

    def stereo_msgs(self, stamp_s: float) -> list[tuple[str, dict]]:
        header = self.header(stamp_s, self.args.camera_frame)  # one grab: both images share the stamp
        left_info, right_info = self.stereo_camera.camera_infos(self.v)
        assert self.stereo_jpegs is not None
        left, right = self.stereo_jpegs
        return [
            (STEREO.left_info_topic, {"header": header, **left_info}),
            (STEREO.right_info_topic, {"header": self.header(stamp_s, "zed_right_camera_optical_frame"), **right_info}),
            (STEREO.left_topic, {"header": header, "format": "bgr8; jpeg compressed bgr8", "data": left}),
            (STEREO.right_topic, {"header": self.header(stamp_s, "zed_right_camera_optical_frame"), "format": "bgr8; jpeg compressed bgr8", "data": right}),
        ]

    def pointcloud_msg(self, stamp_s: float) -> dict:
        w, h = self.args.width // 4, self.args.height // 4
        u, v = np.meshgrid(np.arange(w) * 4.0, np.arange(h) * 4.0)
        z = np.ones_like(u)
        cx, cy = (self.args.width - 1) / 2, (self.args.height - 1) / 2
        points = np.zeros((h * w,), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "<f4"), ("rgb", "<u4"), ("pad", "V12")])
        points["x"] = ((u - cx) / self.fx).reshape(-1)
        points["y"] = ((v - cy) / self.fx).reshape(-1)
        points["z"] = z.reshape(-1)
        points["rgb"] = (200 << 16) | (100 << 8) | 50
        fields = [
            {"name": n, "offset": o, "datatype": 7, "count": 1} for n, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))
        ]
        return {
            "header": self.header(stamp_s, self.args.camera_frame), "height": h, "width": w, "fields": fields,
            "is_bigendian": False, "point_step": 32, "row_step": 32 * w, "data": points.tobytes(), "is_dense": True,
        }

    async def run_robot(self) -> None:
        last = time.monotonic()
        tick = 0
        camera_every = max(1, round(self.args.odom_hz / self.args.camera_hz))
        while True:
            await asyncio.sleep(1.0 / self.args.odom_hz)
            now = time.monotonic()
            dt, last = now - last, now
            v = min(max(self.cmd[0], -MAX_LINEAR_MPS), MAX_LINEAR_MPS)
            w = min(max(self.cmd[1], -MAX_ANGULAR_RPS), MAX_ANGULAR_RPS)
            self.x += v * dt * math.cos(self.yaw + w * dt / 2)
            self.y += v * dt * math.sin(self.yaw + w * dt / 2)
            self.yaw = math.remainder(self.yaw + w * dt, 2 * math.pi)
            stamp = time.time()
            self.publish("/odom", self.odom_msg(stamp))
            tick += 1
            if tick % self.args.odom_hz == 0:
                self.publish("/battery_state", {"header": self.header(stamp, ""), "voltage": 12.1, "percentage": 0.87})
            if tick % camera_every == 0:
                self.publish("/camera/depth/camera_info", self.camera_info_msg(stamp))
                if self.args.stereo:
                    for topic, msg in self.stereo_msgs(stamp):
                        self.publish(topic, msg)
                elif self.args.pointcloud:
                    self.publish("/camera/points", self.pointcloud_msg(stamp))
                else:
                    for topic, msg in self.color_msgs(stamp + 0.003):
                        self.publish(topic, msg)
                    if self.subscribed(DEPTH_TOPIC):
                        self.publish(DEPTH_TOPIC, self.depth_msg(stamp))
                    for topic in (COMPRESSED_DEPTH_TOPIC, REPUBLISHED_DEPTH_TOPIC):
                        if self.subscribed(topic):
                            self.publish(topic, self.compressed_depth_msg(stamp))
                self.frame_index = (self.frame_index + 1) % len(self.depths)


async def amain(args: argparse.Namespace) -> None:
    robot = FakeTurtlebot(args)
    async with serve(robot.handle, "127.0.0.1", args.port, max_size=args.max_size, compression=None) as server:
        port = server.sockets[0].getsockname()[1]
        print(f"LISTENING {port}", flush=True)
        await robot.run_robot()


def main() -> None:
    parser = argparse.ArgumentParser(description="Fake rosbridge server playing a TurtleBot3 with a depth camera.")
    parser.add_argument("--port", type=int, default=9090, help="0 = any free port (printed)")
    parser.add_argument("--ros-version", type=int, choices=(1, 2), default=2)
    parser.add_argument("--stamped", action="store_true", help="cmd_vel is TwistStamped (Jazzy and later)")
    parser.add_argument("--no-rosapi", dest="rosapi", action="store_false")
    parser.add_argument("--color", choices=("rgb8", "jpeg", "none"), default="rgb8")
    parser.add_argument("--pointcloud", action="store_true", help="publish a PointCloud2 instead of depth + colour")
    parser.add_argument("--stereo", action="store_true", help="publish a rectified stereo pair (JPEG) + CameraInfo instead")
    parser.add_argument("--stereo-depth-m", type=float, default=1.0, help="distance of the plane the stereo pair sees")
    parser.add_argument("--bigendian", action="store_true", help="publish depth big-endian")
    parser.add_argument("--depth-source", choices=("wall", "redwood"), default="wall")
    parser.add_argument("--fixtures", default="../../shared/fixtures", help="the shared fixtures folder (redwood)")
    parser.add_argument("--depth-encoding", choices=("16UC1", "32FC1"), default="16UC1")
    parser.add_argument("--depth-codec", choices=("png", "rvl"), default="png", help="of the compressedDepth topic")
    parser.add_argument("--jpeg-quality", type=int, default=95)
    parser.add_argument("--camera-frame", default="camera_optical_frame", help="header.frame_id of camera messages")
    parser.add_argument("--tf-static", action="store_true", help="publish the static TF tree on /tf_static")
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--height", type=int, default=48)
    parser.add_argument("--odom-hz", type=int, default=30)
    parser.add_argument("--camera-hz", type=float, default=5.0)
    parser.add_argument("--max-size", type=int, default=1024 * 1024, help="largest frame accepted from a client")
    args = parser.parse_args()
    try:
        asyncio.run(amain(args))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
