"""A ROS 2 TurtleBot3 with a depth camera, reached over Zenoh (test peer, not product code).

Plays what zenoh-bridge-ros2dds (or rmw_zenoh) puts on Zenoh for a real robot: ROS 2 CDR samples
(rosbags' typestore) on the topics' key expressions. It integrates the `cmd_vel` it reads into
odometry (`--odom-hz`), publishes `/tf_static` (the TurtleBot3 + ZED Mini tree) once at start as a
transient-local topic is kept: for the bridge scheme answering every query (the bridge's publication
cache), for rmw_zenoh from an advanced publisher's cache (as rmw_zenoh does), and at
`--camera-hz` the real Redwood RGB-D frames of the shared fixtures: compressedDepth (`--depth-codec`
png | rvl) and JPEG colour as `sensor_msgs/CompressedImage`, with `sensor_msgs/CameraInfo`; a
`sensor_msgs/BatteryState` each second. With `--token KEY` it declares a liveliness token, as a
robot-side process does so that the link notices it leave (Zenoh drops the token with the session).

Side channel for tests: every command received on cmd_vel is printed as one line
`CMD <time.time()> <linear m/s> <angular rad/s>`, every transform received on `/tf` as
`TF <parent> <child> <x> <y> <z> <qx> <qy> <qz> <qw>`; "READY" once the session is open.

Run:  python -m tests.peers.zenoh_robot --mode peer --listen tcp/127.0.0.1:7448 --token rf/bot/alive
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

import cv2
import numpy as np
import zenoh
import zenoh.ext

from peers.rosbridge_server import redwood_frames
from rf.links import compressed_depth, ros2_cdr
from rf.links import ros_messages as rm
from rf.links.zenoh_keys import TopicKeys

MAX_LINEAR_MPS = 0.22
MAX_ANGULAR_RPS = 2.84
CAMERA_FRAME = "zed_left_camera_frame_optical"
_SAY_LOCK = threading.Lock()


def say(line: str) -> None:
    """One side-channel line as one write. cmd_vel and /tf arrive on different zenoh threads, and
    print() writes the text and its newline separately: two threads printing at once interleaved
    ("CMD ...TF map odom ...", then an empty line), which the test's reader could not parse."""
    with _SAY_LOCK:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def tf_static_msg() -> dict:
    """base_footprint → base_link → zed_camera_link → zed_left_camera_frame → its optical frame."""
    chain = [  # parent, child, (x, y, z) m, (x, y, z, w) rotation
        ("base_footprint", "base_link", (0.0, 0.0, 0.010), (0.0, 0.0, 0.0, 1.0)),
        ("base_link", "zed_camera_link", (0.064, 0.0, 0.150), (0.0, 0.0, 0.0, 1.0)),
        ("zed_camera_link", "zed_left_camera_frame", (0.0, 0.0315, 0.0), (0.0, 0.0, 0.0, 1.0)),
        ("zed_left_camera_frame", CAMERA_FRAME, (0.0, 0.0, 0.0), (-0.5, 0.5, -0.5, 0.5)),
    ]
    return {"transforms": [
        {"header": {"stamp": rm.ros_stamp(0.0, 2), "frame_id": parent}, "child_frame_id": child,
         "transform": {"translation": dict(zip("xyz", t)), "rotation": dict(zip("xyzw", q))}}
        for parent, child, t, q in chain
    ]}  # fmt: skip


class ZenohRobot:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.keys = TopicKeys(args.key_scheme, args.namespace, 0, args.distro)
        self.cmd_type = "geometry_msgs/msg/TwistStamped" if args.stamped else "geometry_msgs/msg/Twist"
        self.x = self.y = self.yaw = 0.0
        self.cmd = (0.0, 0.0)
        self.lock = threading.Lock()
        self.depths, colors_bgr, self.fx, self.cx, self.cy = redwood_frames(args.fixtures, args.width, args.height)
        self.compressed = [compressed_depth.encode(d, args.depth_codec) for d in self.depths]  # encoded once
        self.jpegs = [cv2.imencode(".jpg", c, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for c in colors_bgr]
        config: dict = {"mode": args.mode, "scouting": {"multicast": {"enabled": False}},
                        "timestamping": {"enabled": True}}  # an advanced publisher's cache needs it (rmw_zenoh enables it)
        if args.listen:
            config["listen"] = {"endpoints": args.listen}
        if args.connect:
            config["connect"] = {"endpoints": args.connect}
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))

    def encode(self, ros_type: str, msg: dict) -> bytes:
        return ros2_cdr.encode(self.args.distro, ros_type, msg)

    def publisher(self, topic: str, ros_type: str) -> zenoh.Publisher:
        return self.session.declare_publisher(self.keys.publish_key(topic, ros_type))

    def on_cmd(self, sample: zenoh.Sample) -> None:
        msg = ros2_cdr.decode(self.args.distro, self.cmd_type, sample.payload.to_bytes())
        command = rm.velocity_from_twist(msg)
        with self.lock:
            self.cmd = (max(-MAX_LINEAR_MPS, min(MAX_LINEAR_MPS, command.linear_mps)),
                        max(-MAX_ANGULAR_RPS, min(MAX_ANGULAR_RPS, command.angular_rps)))
        say(f"CMD {time.time():.6f} {command.linear_mps!r} {command.angular_rps!r}")

    def on_tf(self, sample: zenoh.Sample) -> None:
        for t in ros2_cdr.decode(self.args.distro, "tf2_msgs/msg/TFMessage", sample.payload.to_bytes())["transforms"]:
            xyz, q = t["transform"]["translation"], t["transform"]["rotation"]
            values = " ".join(repr(v) for v in (xyz["x"], xyz["y"], xyz["z"], q["x"], q["y"], q["z"], q["w"]))
            say(f"TF {t['header']['frame_id']} {t['child_frame_id']} {values}")

    def header(self, stamp_s: float, frame_id: str) -> dict:
        return {"stamp": rm.ros_stamp(stamp_s, 2), "frame_id": frame_id}

    def run(self) -> None:
        args = self.args
        tf_type = "tf2_msgs/msg/TFMessage"
        tf_payload = self.encode(tf_type, tf_static_msg())
        keep = [self.session.declare_subscriber(self.keys.subscribe_key("/cmd_vel", self.cmd_type), self.on_cmd)]
        keep.append(self.session.declare_subscriber(self.keys.subscribe_key("/tf", tf_type), self.on_tf))
        tf_key = self.keys.publish_key("/tf_static", tf_type)
        if args.key_scheme == "rmw_zenoh":
            tf_static = zenoh.ext.declare_advanced_publisher(self.session, tf_key, cache=zenoh.ext.CacheConfig(max_samples=1),
                                                             publisher_detection=True)
            keep.append(tf_static)
        else:
            tf_static = self.session.declare_publisher(tf_key)
            keep.append(self.session.declare_queryable(tf_key, lambda query: query.reply(tf_key, tf_payload)))
        if args.token:
            keep.append(self.session.liveliness().declare_token(args.token))
        odom = self.publisher("/odom", "nav_msgs/msg/Odometry")
        battery = self.publisher("/battery_state", "sensor_msgs/msg/BatteryState")
        depth = self.publisher("/camera/depth/compressedDepth", "sensor_msgs/msg/CompressedImage")
        color = self.publisher("/camera/color/compressed", "sensor_msgs/msg/CompressedImage")
        info = self.publisher("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo")
        tf_static.put(tf_payload)
        say("READY")
        dt = 1.0 / args.odom_hz
        next_camera = next_battery = time.monotonic()
        frame_index = 0
        while True:
            time.sleep(dt)
            with self.lock:
                v, w = self.cmd
            self.yaw += w * dt
            self.x += v * math.cos(self.yaw) * dt
            self.y += v * math.sin(self.yaw) * dt
            now_s = time.time()
            odom.put(self.encode("nav_msgs/msg/Odometry", {
                "header": self.header(now_s, "odom"), "child_frame_id": "base_footprint",
                "pose": {"pose": {"position": {"x": self.x, "y": self.y, "z": 0.0},
                                  "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(self.yaw / 2), "w": math.cos(self.yaw / 2)}}},
                "twist": {"twist": {"linear": {"x": v}, "angular": {"z": w}}},
            }))
            if time.monotonic() >= next_battery:
                next_battery += 1.0
                battery.put(self.encode("sensor_msgs/msg/BatteryState", {
                    "header": self.header(now_s, "base_link"), "voltage": 11.9, "percentage": 87.0, "present": True}))
            if args.camera_hz > 0 and time.monotonic() >= next_camera:
                next_camera += 1.0 / args.camera_hz
                header = self.header(now_s, CAMERA_FRAME)
                w_px, h_px = args.width, args.height
                info.put(self.encode("sensor_msgs/msg/CameraInfo", {
                    "header": header, "width": w_px, "height": h_px, "distortion_model": "plumb_bob",
                    "d": np.zeros(5), "k": [self.fx, 0, self.cx, 0, self.fx, self.cy, 0, 0, 1],
                    "r": np.eye(3).reshape(-1), "p": [self.fx, 0, self.cx, 0, 0, self.fx, self.cy, 0, 0, 0, 1, 0]}))
                format_field, data = self.compressed[frame_index]
                color.put(self.encode("sensor_msgs/msg/CompressedImage", {"header": header, "format": "jpeg", "data": self.jpegs[frame_index]}))
                depth.put(self.encode("sensor_msgs/msg/CompressedImage", {"header": header, "format": format_field, "data": data}))
                frame_index = (frame_index + 1) % len(self.depths)


def main() -> None:
    parser = argparse.ArgumentParser(description="Fake TurtleBot3 + depth camera on Zenoh (ROS 2 CDR).")
    parser.add_argument("--mode", choices=("peer", "client"), default="peer")
    parser.add_argument("--listen", action="append", default=[], help="zenoh endpoint, e.g. tcp/127.0.0.1:7448")
    parser.add_argument("--connect", action="append", default=[], help="zenoh endpoint of a router or peer")
    parser.add_argument("--key-scheme", choices=("ros2dds", "rmw_zenoh"), default="ros2dds")
    parser.add_argument("--namespace", default="")
    parser.add_argument("--distro", choices=("humble", "jazzy"), default="humble")
    parser.add_argument("--stamped", action="store_true", help="cmd_vel is TwistStamped (Jazzy)")
    parser.add_argument("--token", default=None, help="declare a liveliness token on this key")
    parser.add_argument("--fixtures", default="../../shared/fixtures")
    parser.add_argument("--depth-codec", choices=("png", "rvl"), default="rvl")
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=90)
    parser.add_argument("--odom-hz", type=float, default=30.0)
    parser.add_argument("--camera-hz", type=float, default=10.0)
    try:
        ZenohRobot(parser.parse_args()).run()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
