"""rosbridge link against a real rosbridge-protocol server (tests/peers/rosbridge_server.py) in a subprocess."""

from __future__ import annotations

import json
import math
import pathlib
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Iterator

import numpy as np
import pytest
import viser.transforms as vtf
from websockets.sync.client import connect

from conftest import require
from rf.links.base import LinkDown, LinkState, Odometry, PointCloudFrame, RgbdFrame, VelocityCommand
from rf.links.rosbridge import RosbridgeLink, RosbridgeLinkConfig
from support import wait_for

TESTS = pathlib.Path(__file__).resolve().parent


def loopback_available() -> bool:
    try:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
        return True
    except OSError:
        return False


class FakeRobotServer:
    """The fake rosbridge robot as a subprocess (so a test can kill it)."""

    def __init__(self, *args: str, port: int = 0) -> None:
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "peers.rosbridge_server", "--port", str(port), *args],
            cwd=TESTS, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )
        ready, _, _ = select.select([self.proc.stdout], [], [], 30.0)  # numba and OpenCV load slowly on a busy machine
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith("LISTENING"):
            self.kill()
            raise RuntimeError(f"fake rosbridge server did not start (got {line!r})")
        self.port = int(line.split()[1])
        self.url = f"ws://127.0.0.1:{self.port}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=5)
        if self.proc.stdout:
            self.proc.stdout.close()

    def call(self, service: str, args: dict | None = None) -> Any:
        with connect(self.url) as ws:
            ws.send(json.dumps({"op": "call_service", "id": "t", "service": service, "args": args or {}}))
            while True:
                reply = json.loads(ws.recv(timeout=5))
                if reply["op"] == "service_response":
                    return reply

    def cmd_log(self) -> list[dict]:
        return self.call("/fake_robot/get_cmd_log")["values"]["commands"]

    def inject(self, kind: str) -> None:
        with connect(self.url) as ws:
            ws.send(json.dumps({"op": "publish", "topic": "/fake_robot/inject", "msg": {"data": kind}}))
            time.sleep(0.05)


@pytest.fixture
def server_factory() -> Iterator[Callable[..., FakeRobotServer]]:
    require("loopback networking", loopback_available(), "needs to bind 127.0.0.1")
    servers: list[FakeRobotServer] = []

    def make(*args: str, port: int = 0) -> FakeRobotServer:
        servers.append(FakeRobotServer(*args, port=port))
        return servers[-1]

    yield make
    for s in servers:
        s.kill()


@pytest.fixture(scope="module")
def shared_server() -> Iterator[FakeRobotServer]:
    """One default robot (rgb8 colour, camera at 15 Hz) for the tests that need no fresh process."""
    require("loopback networking", loopback_available(), "needs to bind 127.0.0.1")
    server = FakeRobotServer("--camera-hz", "15")
    yield server
    server.kill()


CAMERA_TOPICS = dict(
    depth_topic="/camera/depth/image", camera_info_topic="/camera/depth/camera_info", color_topic="/camera/color/image"
)


def make_link(url: str, **overrides: Any) -> RosbridgeLink:
    base = dict(url=url, reconnect_min_s=0.05, reconnect_max_s=0.4, connect_timeout_s=1.0, service_timeout_s=1.0)
    base.update(overrides)
    link = RosbridgeLink(RosbridgeLinkConfig(**base))
    link.start()
    return link


@pytest.fixture
def open_link() -> Iterator[Callable[..., RosbridgeLink]]:
    """`make_link` whose links are closed when the test ends, whatever happened."""
    made: list[RosbridgeLink] = []

    def make(url: str, **overrides: Any) -> RosbridgeLink:
        made.append(make_link(url, **overrides))
        return made[-1]

    yield make
    for link in made:
        link.close()


def drive(link: RosbridgeLink, command: VelocityCommand, seconds: float, hz: float = 20.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.send_velocity(command)
        time.sleep(1.0 / hz)


# ---- connecting and driving ------------------------------------------------------------------------

def test_discovers_type_zero_first_and_odometry_follows_the_drive(server_factory, open_link) -> None:
    server = server_factory()
    link = open_link(server.url)
    odom: list[Odometry] = []
    link.odometry.subscribe(odom.append)
    wait_for(lambda: link.connected, what="connected")
    assert "geometry_msgs/msg/Twist" in link.status.detail
    drive(link, VelocityCommand(0.2, 0.0), 0.5)
    link.send_velocity(VelocityCommand.zero())
    time.sleep(0.15)
    log = server.cmd_log()
    assert log[0]["linear"] == 0.0 and log[0]["angular"] == 0.0  # zero before anything else
    assert any(c["linear"] == 0.2 for c in log)
    x, _, _ = odom[-1].T_odom_base.translation()
    assert 0.05 < x < 0.2  # ~0.2 m/s for ~0.5 s
    assert abs(odom[-1].stamp_s - time.time()) < 2.0  # stamps are on the wall clock
    link.close()  # its own zero: test_close_commands_zero_on_its_own (here zero was sent just before)
    with pytest.raises(LinkDown):
        link.send_velocity(VelocityCommand(0.1, 0.0))


@pytest.mark.parametrize("ros_version", ["2", "1"])
def test_publishes_the_localisers_map_to_odom_on_tf_when_asked(server_factory, ros_version: str) -> None:
    server = server_factory("--ros-version", ros_version)
    T_map_odom = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_z_radians(0.3), np.array([1.5, -0.25, 0.0]))
    link = RosbridgeLink(RosbridgeLinkConfig(url=server.url, map_to_odom_topic="/tf", map_to_odom_rate_hz=20.0,
                                             reconnect_min_s=0.05, connect_timeout_s=1.0))
    link.provide_map_to_odom(lambda: T_map_odom)
    link.start()
    try:
        wait_for(lambda: len(server.call("/fake_robot/get_tf_log")["values"]["transforms"]) >= 10, 10, "map → odom on /tf")
        start = time.time()
        transforms = server.call("/fake_robot/get_tf_log")["values"]["transforms"]
    finally:
        link.close()
    for t in transforms:
        assert (t["parent"], t["child"]) == ("map", "odom")
        np.testing.assert_allclose(t["xyz"], [1.5, -0.25, 0.0], atol=1e-9)
        np.testing.assert_allclose(t["xyzw"], [0.0, 0.0, math.sin(0.15), math.cos(0.15)], atol=1e-9)
        assert abs(t["stamp_s"] - start) < 5.0  # on the wall clock
    gaps = np.diff([t["stamp_s"] for t in transforms])
    assert 0.03 < float(np.median(gaps)) < 0.1  # 20 Hz asked


def test_without_a_map_to_odom_topic_nothing_goes_to_tf(server_factory, open_link) -> None:
    server = server_factory()
    link = open_link(server.url)
    link.provide_map_to_odom(lambda: vtf.SE3.identity())
    wait_for(lambda: link.connected, what="connected")
    time.sleep(0.3)
    assert server.call("/fake_robot/get_tf_log")["values"]["transforms"] == []


def test_close_commands_zero_on_its_own(server_factory, open_link) -> None:
    """The last command before close() is a moving one; close() alone must stop the robot.

    The link's own command watchdog is off, so the zero can only come from close().
    """
    server = server_factory()
    link = open_link(server.url, command_timeout_ms=None)
    wait_for(lambda: link.connected, what="connected")
    link.send_velocity(VelocityCommand(0.1, -0.3))
    wait_for(lambda: server.cmd_log()[-1]["linear"] == 0.1, what="the moving command")
    link.close()
    log = [(c["linear"], c["angular"]) for c in server.cmd_log()]
    assert log[-2:] == [(0.1, -0.3), (0.0, 0.0)]  # the moving command, then close()'s zero


@pytest.mark.parametrize("ros_version", ["1", "2"])
def test_twist_stamped_and_ros1_names(server_factory, open_link, ros_version: str) -> None:
    server = server_factory("--ros-version", ros_version, "--stamped")
    link = open_link(server.url)
    wait_for(lambda: link.connected)
    expected = "geometry_msgs/msg/TwistStamped" if ros_version == "2" else "geometry_msgs/TwistStamped"
    assert expected in link.status.detail
    link.send_velocity(VelocityCommand(0.1, -0.3))
    wait_for(lambda: any(c["angular"] == -0.3 for c in server.cmd_log()), what="stamped command")
    odom: list[Odometry] = []
    link.odometry.subscribe(odom.append)
    wait_for(lambda: bool(odom), what="odometry with ROS %s stamps" % ros_version)


def test_without_rosapi_falls_back_to_config(server_factory, open_link) -> None:
    server = server_factory("--no-rosapi", "--stamped")
    link = open_link(server.url, ros_version=2, twist_stamped=True)
    wait_for(lambda: link.connected)
    link.send_velocity(VelocityCommand(0.05, 0.0))
    wait_for(lambda: any(c["linear"] == 0.05 for c in server.cmd_log()))


def test_wrong_configured_type_is_reported_by_the_robot(server_factory, open_link) -> None:
    server = server_factory("--no-rosapi", "--stamped")
    link = open_link(server.url, ros_version=2, twist_stamped=False)  # robot wants TwistStamped
    wait_for(lambda: link.connected)
    wait_for(lambda: any("does not match" in str(m.get("msg")) for m in link.status_messages), what="status error")


# ---- camera ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("compression, color", [("none", "rgb8"), ("cbor", "rgb8"), ("cbor", "jpeg"), ("none", "jpeg")])
def test_rgbd_frames(server_factory, shared_server, open_link, compression: str, color: str) -> None:
    server = shared_server if color == "rgb8" else server_factory("--color", color, "--camera-hz", "10")
    topics = dict(CAMERA_TOPICS)
    if color == "jpeg":
        topics["color_topic"] = "/camera/color/image/compressed"
    link = open_link(server.url, compression=compression, **topics)
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: len(frames) >= 2, what="two RGB-D frames")
    f = frames[-1]
    assert f.depth.shape == (48, 64) and f.depth.dtype == np.uint16 and f.depth_scale_m == 0.001
    assert np.all(f.depth == 1000)  # the wall 1 m ahead, with row padding removed
    assert f.camera.width == 64 and f.camera.fx == pytest.approx(64 / (2 * np.tan(np.radians(42.5))))
    assert f.color is not None and f.color.shape == (48, 64, 3)
    rgb = f.color if f.color_order == "rgb" else f.color[:, :, ::-1]
    # The pattern: red grows with u, green with v, blue constant 128 (JPEG: approximately).
    tol = 1 if color == "rgb8" else 12
    assert abs(int(rgb[0, -1, 0]) - 255) <= tol and abs(int(rgb[-1, 0, 1]) - 255) <= tol
    assert abs(int(rgb[20, 20, 2]) - 128) <= tol
    assert abs(f.stamp_s - time.time()) < 2.0
    assert link.bad_messages == 0


def test_big_endian_depth(server_factory, open_link) -> None:
    server = server_factory("--bigendian", "--color", "none")
    link = open_link(server.url, depth_topic=CAMERA_TOPICS["depth_topic"], camera_info_topic=CAMERA_TOPICS["camera_info_topic"])
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: bool(frames))
    assert np.all(frames[0].depth == 1000) and frames[0].color is None


@pytest.mark.parametrize("compression", ["none", "cbor"])
def test_pointcloud2(server_factory, open_link, compression: str) -> None:
    server = server_factory("--pointcloud")
    link = open_link(server.url, pointcloud_topic="/camera/points", compression=compression)
    clouds: list[PointCloudFrame] = []
    link.points.subscribe(clouds.append)
    wait_for(lambda: bool(clouds))
    c = clouds[0]
    assert c.points_camera.shape == (16 * 12, 3) and c.points_camera.dtype == np.float32
    assert np.allclose(c.points_camera[:, 2], 1.0)  # optical frame: z forward
    assert c.colors is not None and tuple(c.colors[0]) == (200, 100, 50)


def test_throttle_rate_limits_heavy_topics(shared_server, open_link) -> None:
    server = shared_server
    link = open_link(server.url, throttle_ms=400, **CAMERA_TOPICS)
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: bool(frames))
    n0 = len(frames)
    time.sleep(1.0)
    assert len(frames) - n0 <= 4  # ≤ 2.5 Hz by the throttle, against 15 Hz published


# ---- compressedDepth, uplink, back-pressure ---------------------------------------------------------

REDWOOD = ("--depth-source", "redwood", "--width", "320", "--height", "180")


@pytest.mark.parametrize("encoding, codec", [("16UC1", "rvl"), ("16UC1", "png"), ("32FC1", "rvl"), ("32FC1", "png")])
def test_compressed_depth_frames_equal_the_raw_ones(server_factory, open_link, fixtures_dir, encoding: str, codec: str) -> None:
    """The same real (Redwood) frames through `<depth>/compressedDepth` and as raw Images: 16UC1
    is lossless (exact), 32FC1's inverse-depth quantisation within its step."""
    server = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--depth-encoding", encoding, "--depth-codec", codec,
                            "--color", "jpeg", "--camera-hz", "10")
    compressed = open_link(server.url, compression="cbor", **dict(CAMERA_TOPICS, depth_topic="/camera/depth/image/compressedDepth",
                                                                   color_topic="/camera/color/image/compressed"))
    raw = open_link(server.url, compression="cbor", **CAMERA_TOPICS)
    got: dict[str, list[RgbdFrame]] = {"compressed": [], "raw": []}
    compressed.rgbd.subscribe(got["compressed"].append)
    raw.rgbd.subscribe(got["raw"].append)
    # Generous: the links' first RVL decode compiles (numba, seconds on a busy machine when uncached).
    wait_for(lambda: len(got["compressed"]) >= 3 and len(got["raw"]) >= 3, timeout_s=30, what="frames on both links")
    by_stamp = {round(f.stamp_s, 6): f for f in got["raw"]}
    pairs = [(f, by_stamp[round(f.stamp_s, 6)]) for f in got["compressed"] if round(f.stamp_s, 6) in by_stamp]
    assert pairs, "no frame seen on both links"
    for c, r in pairs:
        assert c.depth.shape == r.depth.shape == (180, 320) and c.depth_scale_m == r.depth_scale_m
        assert c.color is not None and c.color.shape == (180, 320, 3)
        if encoding == "16UC1":
            np.testing.assert_array_equal(c.depth, r.depth)
        else:
            valid = np.isfinite(r.depth)
            np.testing.assert_array_equal(np.isfinite(c.depth), valid)
            assert np.all(np.abs(c.depth[valid] - r.depth[valid]) <= r.depth[valid] ** 2 / 10100 * 1.01 + 1e-6)
    uplink = compressed.uplink()
    assert uplink.transport == f"compressedDepth {codec} ({encoding}) + jpeg colour"
    assert raw.uplink().transport == f"raw {encoding}"  # the peer publishes JPEG colour only
    assert compressed.bad_messages == 0


def test_depth_transport_is_learnt_from_the_topic_type(server_factory, open_link, fixtures_dir) -> None:
    """A depth topic not named */compressedDepth (an `image_transport republish` output) that rosapi
    says is a CompressedImage is read as compressedDepth; forced raw, the robot refuses the type."""
    server = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--depth-codec", "rvl", "--color", "none")
    info = CAMERA_TOPICS["camera_info_topic"]
    link = open_link(server.url, depth_topic="/camera/depth/republished", camera_info_topic=info)
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: bool(frames), timeout_s=30, what="a compressedDepth frame")
    assert link.uplink().transport == "compressedDepth rvl (16UC1)"
    forced = open_link(server.url, depth_topic="/camera/depth/republished", camera_info_topic=info, depth_transport="raw")
    wait_for(lambda: any("does not match" in str(m.get("msg")) for m in forced.status_messages), what="type refused")
    without_rosapi = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--no-rosapi")
    fallback = open_link(without_rosapi.url, depth_topic="/camera/depth/image", camera_info_topic=info)
    got: list[RgbdFrame] = []
    fallback.rgbd.subscribe(got.append)
    wait_for(lambda: bool(got), what="a raw frame without rosapi")
    assert fallback.uplink().transport.startswith("raw 16UC1")


def test_a_corrupt_compressed_depth_frame_is_counted_and_survived(server_factory, open_link, fixtures_dir) -> None:
    server = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--depth-codec", "rvl", "--color", "none", "--camera-hz", "10")
    link = open_link(server.url, depth_topic="/camera/depth/image/compressedDepth", camera_info_topic=CAMERA_TOPICS["camera_info_topic"])
    frames: list[RgbdFrame] = []
    link.rgbd.subscribe(frames.append)
    wait_for(lambda: bool(frames), timeout_s=30, what="a first frame")
    server.inject("bad_compressed_depth")
    wait_for(lambda: link.bad_messages >= 1, what="the corrupt frame counted")
    n = len(frames)
    wait_for(lambda: len(frames) > n + 2, what="frames after the corrupt one")
    assert link.connected


def test_uplink_is_measured(server_factory, open_link, fixtures_dir) -> None:
    server = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--depth-codec", "rvl", "--color", "jpeg", "--camera-hz", "10")
    link = open_link(server.url, compression="cbor", **dict(CAMERA_TOPICS, depth_topic="/camera/depth/image/compressedDepth",
                                                             color_topic="/camera/color/image/compressed"))
    sizes: list[int] = []
    original = link.handle_frame
    link.handle_frame = lambda frame: (sizes.append(len(frame)), original(frame))[1]  # type: ignore[method-assign]
    wait_for(lambda: len(sizes) > 60, timeout_s=10, what="a second of messages")
    time.sleep(2.2)  # a whole window
    status = link.uplink()
    n0, t0 = len(sizes), time.monotonic()
    time.sleep(2.0)
    expected_mbps = sum(sizes[n0:]) * 8 / 1e6 / (time.monotonic() - t0)
    assert status.mbps is not None and 0.6 * expected_mbps < link.uplink().mbps < 1.5 * expected_mbps
    assert status.frame_rate_hz is not None and 6 <= status.frame_rate_hz <= 12  # 10 Hz published
    assert status.frame_age_ms is not None and 0 <= status.frame_age_ms < 500
    assert status.decode_ms is not None and status.decode_ms > 0
    assert status.throttle_ms == 0


def subscribes(server: FakeRobotServer, topic: str) -> list[int]:
    log = server.call("/fake_robot/get_subscribe_log")["values"]["subscribes"]
    return [s["throttle_rate"] for s in log if s["topic"] == topic]


@pytest.mark.timeout(90)
def test_back_pressure_raises_the_throttle_while_frames_queue_and_lowers_it_after(server_factory, open_link, fixtures_dir) -> None:
    """A server that takes 60 ms a frame against a 30 Hz camera: frames queue on the link (ages
    grow), the link re-subscribes at a larger throttle_rate until they stop; when the server is
    fast again the throttle comes back down to the configured one."""
    server = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--depth-codec", "rvl", "--color", "none", "--camera-hz", "30")
    link = open_link(server.url, depth_topic="/camera/depth/image/compressedDepth", camera_info_topic=CAMERA_TOPICS["camera_info_topic"])
    slow = {"on": True}
    ages: list[tuple[float, float]] = []

    def consumer(frame: RgbdFrame) -> None:
        ages.append((time.monotonic(), time.time() - frame.stamp_s))
        if slow["on"]:
            time.sleep(0.06)  # a listener on the link's thread: the link reads no faster than this

    link.rgbd.subscribe(consumer)
    topic = "/camera/depth/image/compressedDepth"
    wait_for(lambda: max(subscribes(server, topic), default=0) >= 60, timeout_s=20, what="the throttle raised")
    raised_at = time.monotonic()
    assert link.uplink().throttle_ms >= 60
    # Once raised far enough (≥ 60 ms), frames stop queueing: their age falls back under the bound.
    wait_for(lambda: bool(ages) and ages[-1][0] > raised_at + 3 and ages[-1][1] < 0.25, timeout_s=20, what="ages recovered")
    slow["on"] = False
    wait_for(lambda: subscribes(server, topic)[-1] == 0, timeout_s=40, what=f"the throttle back to the configured 0 ms ({subscribes(server, topic)})")
    assert link.uplink().throttle_ms == 0
    assert subscribes(server, CAMERA_TOPICS["camera_info_topic"]) == [0]  # light topics are never re-subscribed


def test_back_pressure_off_keeps_the_throttle(server_factory, open_link, fixtures_dir) -> None:
    server = server_factory(*REDWOOD, "--fixtures", str(fixtures_dir), "--depth-codec", "rvl", "--color", "none", "--camera-hz", "30")
    link = open_link(server.url, depth_topic="/camera/depth/image/compressedDepth", camera_info_topic=CAMERA_TOPICS["camera_info_topic"],
                     backpressure=False, throttle_ms=10)
    link.rgbd.subscribe(lambda frame: time.sleep(0.06))
    time.sleep(6.0)
    assert subscribes(server, "/camera/depth/image/compressedDepth") == [10]


# ---- faults ---------------------------------------------------------------------------------------

def test_robot_killed_and_restarted(server_factory, open_link) -> None:
    server = server_factory()
    link = open_link(server.url)
    states: list[LinkState] = []
    link.status_changed.subscribe(lambda s: states.append(s.state))
    wait_for(lambda: link.connected)
    drive(link, VelocityCommand(0.15, 0.3), 0.3)
    port = server.port
    server.kill()
    wait_for(lambda: link.status.state is LinkState.DISCONNECTED, timeout_s=3.0, what="disconnect noticed")
    assert server.url in link.status.detail
    stale = VelocityCommand(0.123, 0.0)
    for _ in range(5):
        with pytest.raises(LinkDown, match="down"):
            link.send_velocity(stale)
        time.sleep(0.05)
    restarted = server_factory(port=port)
    t0 = time.monotonic()
    wait_for(lambda: link.connected, timeout_s=5.0, what="reconnect")
    assert time.monotonic() - t0 < 5.0
    assert link.status.reconnects == 1
    time.sleep(0.2)
    log = restarted.cmd_log()
    assert log and log[0] == {**log[0], "linear": 0.0, "angular": 0.0}  # first thing the robot sees: zero
    assert all(c["linear"] in (0.0,) for c in log)  # nothing from before the outage, nothing stale
    link.send_velocity(VelocityCommand(0.05, 0.0))
    wait_for(lambda: restarted.cmd_log()[-1]["linear"] == 0.05, what="new command after reconnect")
    assert LinkState.DISCONNECTED in states and states[-1] is LinkState.CONNECTED


def test_link_survives_malformed_frames(shared_server, open_link) -> None:
    server = shared_server
    link = open_link(server.url, max_message_mb=1.0, **CAMERA_TOPICS)
    odom: list[Odometry] = []
    link.odometry.subscribe(odom.append)
    wait_for(lambda: link.connected and bool(odom))
    for kind in ("invalid_json", "unknown_op", "wrong_types", "bad_image", "garbage_binary", "unsubscribed_topic"):
        before = link.bad_messages
        server.inject(kind)
        wait_for(lambda: link.bad_messages > before, what=f"{kind} to be noticed")
        assert link.connected, kind
    # An oversized frame breaks the websocket (close 1009); the link reconnects and carries on.
    server.inject("oversized")
    wait_for(lambda: link.status.reconnects >= 1 and link.connected, what="reconnect after an oversized frame")
    n = len(odom)
    wait_for(lambda: len(odom) > n + 3, what="odometry after the faults")
    link.send_velocity(VelocityCommand(0.02, 0.0))
    wait_for(lambda: server.cmd_log()[-1]["linear"] == 0.02)


def test_server_survives_malformed_client_frames(shared_server) -> None:
    server = shared_server
    commands_before = len(server.cmd_log())
    with connect(server.url) as ws:
        for frame in ['{"op": ', '[1, 2]', '{"op": "fly"}', '{"op": "publish", "topic": "/cmd_vel", "msg": {"linear": "fast"}}',
                      '{"op": "subscribe", "topic": 42}', '{"op": "advertise", "topic": "/cmd_vel", "type": "std_msgs/msg/String"}']:
            ws.send(frame)
            reply = json.loads(ws.recv(timeout=5))
            assert reply["op"] == "status" and reply["level"] == "error", frame
    with pytest.raises(Exception):  # oversized: the server closes that connection (1009) …
        with connect(server.url, max_size=None) as ws:
            ws.send("x" * (2 * 1024 * 1024))
            ws.recv(timeout=5)
    assert server.call("/rosapi/topic_type", {"topic": "/odom"})["values"]["type"] == "nav_msgs/msg/Odometry"  # … and lives on
    assert len(server.cmd_log()) == commands_before  # the malformed publish was not taken as a command


def test_commands_from_many_threads(shared_server, open_link) -> None:
    server = shared_server
    link = open_link(server.url)
    wait_for(lambda: link.connected)
    wait_for(lambda: bool(server.cmd_log()) and server.cmd_log()[-1]["linear"] == 0.0, what="the zero on connect")
    before = len(server.cmd_log())
    errors: list[BaseException] = []

    def worker(k: int) -> None:
        try:
            for i in range(20):
                link.send_velocity(VelocityCommand(0.01 * k, 0.001 * i))
        except BaseException as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(1, 5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    wait_for(lambda: len(server.cmd_log()) >= before + 80, what="all 80 commands")


def test_unreachable_robot_reports_and_refuses(open_link) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once the socket closes
    link = open_link(f"ws://127.0.0.1:{port}")
    wait_for(lambda: link.status.state is LinkState.DISCONNECTED)
    with pytest.raises(LinkDown, match=str(port)):
        link.send_velocity(VelocityCommand(0.1, 0.0))


def test_close_while_the_robot_is_away_is_prompt(open_link) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = open_link(f"ws://127.0.0.1:{port}", reconnect_min_s=10.0, reconnect_max_s=10.0)
    wait_for(lambda: link.status.state is LinkState.DISCONNECTED)
    t0 = time.monotonic()
    link.close()  # in the middle of a 10 s backoff: a close that sat it out is far past the bound
    assert time.monotonic() - t0 < 5.0  # did not sit out the backoff (a loaded machine's join fits)
    assert link.status.state is LinkState.CLOSED
    assert not link._thread.is_alive()


def test_link_commands_zero_when_commands_stop_coming(shared_server, open_link) -> None:
    server = shared_server
    link = open_link(server.url, command_timeout_ms=300)
    events = []
    link.events.subscribe(events.append)
    wait_for(lambda: link.connected)
    link.send_velocity(VelocityCommand(0.07, 0.0))  # … and then the arbiter falls silent
    wait_for(lambda: server.cmd_log()[-1]["linear"] == 0.07, what="the moving command")
    wait_for(lambda: any(e.kind == "command_timeout" for e in events), timeout_s=3.0, what="the link's own stop")
    assert server.cmd_log()[-1]["linear"] == 0.0


def test_idle_link_leaves_cmd_vel_alone(shared_server, open_link) -> None:
    """With nobody driving the arbiter streams zeros; only a short burst of them reaches /cmd_vel."""
    server = shared_server
    link = open_link(server.url, idle_zero_count=3)
    wait_for(lambda: link.connected)
    wait_for(lambda: bool(server.cmd_log()) and server.cmd_log()[-1]["linear"] == 0.0, what="the zero on connect")
    connected_at = len(server.cmd_log())
    drive(link, VelocityCommand.zero(), 1.0, hz=30)  # idle: the arbiter's steady zeros
    assert len(server.cmd_log()) == connected_at  # the connect zero was the last thing published
    drive(link, VelocityCommand(0.05, -0.2), 0.3, hz=30)
    stopped_at = time.time()
    drive(link, VelocityCommand.zero(), 5.0, hz=30)  # stopped: 150 zeros from the arbiter in 5 s
    after_stop = [c for c in server.cmd_log() if c["t"] >= stopped_at]
    assert [(c["linear"], c["angular"]) for c in after_stop] == [(0.0, 0.0)] * 3
    assert all(c["t"] - stopped_at < 0.3 for c in after_stop)  # the burst, then 4.7 s of silence
    drive(link, VelocityCommand(-0.05, 0.2), 0.2, hz=30)  # driving again publishes at once, reverse too
    wait_for(lambda: server.cmd_log()[-1]["linear"] == -0.05, what="the reverse command")
