"""Drive a ROS robot (TurtleBot3 + ZED) through a rosbridge v2 websocket server.

The link runs an asyncio event loop on a thread of its own; the `RobotLink` methods stay
synchronous and thread-safe. Per connection:
  1. discover the cmd_vel type through `/rosapi/topic_type` (when `cmd_vel_type: auto`), and for
     camera topics given as lists of names (ZED wrapper 5.x and 4.x spell them differently) the
     first that exists through `/rosapi/topics`,
  2. advertise cmd_vel and publish zero velocity,
  3. subscribe odometry, battery, `/tf_static` (the camera mount), camera (heavy topics with
     queue_length 1 and throttle_rate); depth as `sensor_msgs/Image` or, on a
     `<depth topic>/compressedDepth` topic (or one rosapi says is a CompressedImage), as
     image_transport's compressedDepth (PNG or RVL, `rf.links.compressed_depth`),
  4. report CONNECTED — only now does `send_velocity` pass commands,
  5. with `map_to_odom_topic` set (e.g. `/tf`), advertise it and publish the localiser's map → odom
     correction there at `map_to_odom_rate_hz` (`tf2_msgs/TFMessage`, `map_frame` → `odom_frame`),
     for a robot whose own stack (Nav2, RViz) wants to see the robot where the operator does.
A command is bound to the connection it was accepted on: if that connection dies before the
command is written, the command is dropped, never replayed on the next connection. Reconnects use
exponential backoff; `close()` publishes zero before hanging up.

The uplink is measured (`uplink()`: Mbit/s, frame rate, frame age, decode cost, transport). With
`backpressure` on, frames that arrive queued — older than the link's own delay by more than
`max_queue_ms`, the fusion worker's backlog bound — raise the camera topics' `throttle_rate`
(re-subscribed under the same id, which rosbridge treats as an update) instead of queueing on the
robot's Wi-Fi, and once frames arrive fresh again it is lowered back towards `throttle_ms`.

`/cmd_vel` is published only while the robot is being driven, plus `idle_zero_count` zeros when
driving stops: the arbiter's steady stream of idle zeros is not forwarded, so this link never
fights Nav2, `teleop_twist_joy` or `twist_mux` for the topic while nobody drives.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import itertools
import json
import logging
import threading
import time
from typing import Any, Callable, Literal, Union

import viser.transforms as vtf
import websockets
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rf.camera import PinholeCamera
from rf.links import compressed_depth
from rf.links import ros_messages as rm
from rf.links.base import LinkDown, LinkEvent, LinkState, RgbdFrame, RobotLink, VelocityCommand
from rf.links.command_watchdog import CommandWatchdog
from rf.links.color_pairing import ColorPairing
from rf.links.quiet_when_idle import QuietWhenIdle
from rf.links.ros_link_config import RosLinkConfig
from rf.links.rosbridge_stereo import RosbridgeStereo, RosbridgeStereoConfig
from rf.links.tf_static import StaticTransforms, is_optical_frame
from rf.links.uplink import BackPressure, UplinkMeter, UplinkStatus

log = logging.getLogger(__name__)


CameraTopic = Union[str, list[str], None]

_CAMERA_ROLES = ("depth_topic", "color_topic", "camera_info_topic", "pointcloud_topic")


def _candidates(value: CameraTopic) -> list[str]:
    return [value] if isinstance(value, str) else list(value or [])


class RosbridgeLinkConfig(RosLinkConfig):
    """`link:` section for a robot behind rosbridge_server (default port 9090)."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["rosbridge"] = "rosbridge"
    url: str = "ws://localhost:9090"
    ros_version: Union[Literal[1, 2], Literal["auto"]] = "auto"  # "auto": learnt from rosapi, else 2
    cmd_vel_type: str = "auto"  # "auto" → ask /rosapi/topic_type; else e.g. geometry_msgs/msg/Twist
    twist_stamped: bool = False  # used when the type is not discovered (Jazzy+: true)
    # Camera topics: a name, or a list of names of which the first that exists is used (asked from
    # /rosapi/topics; without rosapi, the first).
    depth_topic: CameraTopic = None  # sensor_msgs/Image, 16UC1 (mm) or 32FC1 (m); or <topic>/compressedDepth
    # How depth arrives. auto: compressedDepth when the topic's name ends in /compressedDepth or
    # rosapi says it is a sensor_msgs/CompressedImage, else a raw Image. The codec (png | rvl) and
    # encoding (16UC1 | 32FC1) of compressedDepth are read from each message's `format`.
    depth_transport: Literal["auto", "raw", "compressedDepth"] = "auto"
    color_topic: CameraTopic = None  # sensor_msgs/Image, or CompressedImage when the name ends in /compressed
    camera_info_topic: CameraTopic = None  # intrinsics of the depth image
    pointcloud_topic: CameraTopic = None  # sensor_msgs/PointCloud2 instead of depth + colour
    # The paper's stereo stream instead: rectified left/right JPEG + camera_info, matched here.
    stereo: RosbridgeStereoConfig | None = None
    pointcloud_axes: Literal["auto", "optical", "body"] = "auto"  # auto: frame_id ending in _optical_frame / _frame_optical
    compression: Literal["none", "cbor"] = "none"
    throttle_ms: int = Field(0, ge=0)  # minimum spacing of heavy (camera) messages
    # Back-pressure: frames that wait on the uplink longer than max_queue_ms (beyond the link's own
    # delay) raise the throttle, up to max_throttle_ms; it falls back to throttle_ms once they do not.
    backpressure: bool = True
    max_queue_ms: float = Field(100.0, gt=0)  # the fusion worker's backlog bound (rf.fusion.pipeline.MAX_BACKLOG_S)
    max_throttle_ms: int = Field(2000, gt=0)
    connect_timeout_s: float = Field(3.0, gt=0)
    service_timeout_s: float = Field(1.0, gt=0)
    # Websocket keepalive: a silent drop (Wi-Fi gone, no TCP reset) is noticed within interval +
    # timeout. The timeout is generous because a pong queues behind camera frames on a slow link.
    ping_interval_s: float | None = Field(2.0, gt=0)  # None disables
    ping_timeout_s: float = Field(5.0, gt=0)
    send_timeout_s: float = Field(1.0, gt=0)
    max_message_mb: float = Field(64.0, gt=0)

    @model_validator(mode="after")
    def _depth_needs_intrinsics(self) -> "RosbridgeLinkConfig":
        if self.depth_topic and not self.camera_info_topic:
            raise ValueError("depth_topic needs camera_info_topic (the depth image's intrinsics)")
        if self.color_topic and not self.depth_topic:
            raise ValueError("color_topic is paired with depth frames: set depth_topic too")
        if any(isinstance(v, list) and not v for v in (getattr(self, r) for r in _CAMERA_ROLES)):
            raise ValueError("a camera topic list must name at least one topic (or use null)")
        return self


def ros_type(package: str, name: str, ros_version: int) -> str:
    """`pkg/msg/Type` on ROS 2, `pkg/Type` on ROS 1."""
    return f"{package}/msg/{name}" if ros_version == 2 else f"{package}/{name}"


class RosbridgeLink(RobotLink):
    def __init__(self, config: RosbridgeLinkConfig | None = None) -> None:
        super().__init__()
        self.config = config or RosbridgeLinkConfig()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ws: Any = None  # the connection commands may go out on (set once fully set up)
        self._closing = False
        self._ever_connected = False
        self._call_ids = itertools.count(1)
        self._pending_calls: dict[str, asyncio.Future] = {}
        self._cmd_type = ""
        self._stamped = False
        self._ros_version = 2
        self._main_task: asyncio.Task | None = None
        self._watchdog = CommandWatchdog(self.config.command_timeout_ms)
        self._idle = QuietWhenIdle(self.config.idle_zero_count)
        self._camera: PinholeCamera | None = None
        self._pairing = ColorPairing(self.config.pair_max_dt_ms / 1000.0, self._emit_rgbd)
        self._tf = StaticTransforms(self.config.base_frame)
        self._mounts_logged: set[str] = set()
        self._stereo = RosbridgeStereo(self.config.stereo, self.rgbd.publish, self._mount_of) if self.config.stereo else None
        # Camera topic names in use: the first candidate until rosapi tells which exist.
        self.topics: dict[str, str | None] = {
            role: next(iter(_candidates(getattr(self.config, role))), None) for role in _CAMERA_ROLES
        }
        self._handlers: dict[str, Callable[[dict], None]] = self._build_handlers()
        self._T_map_odom: Callable[[], vtf.SE3] | None = None
        self.bad_messages = 0  # frames or messages that could not be understood (logged, survived)
        self.depth_without_camera_info = 0  # depth frames dropped while no CameraInfo had arrived yet
        self.status_messages: collections.deque = collections.deque(maxlen=50)  # rosbridge "status" ops
        self.meter = UplinkMeter()
        self.backpressure = BackPressure(self.config.throttle_ms, self.config.max_throttle_ms, self.config.max_queue_ms / 1000.0)
        self._depth_compressed = self.config.depth_transport == "compressedDepth"
        self._wire = {"depth": "", "color": ""}  # what the camera messages turned out to be (telemetry)
        self._camera_requests: list[dict] = []  # the heavy subscriptions, re-sent when the throttle changes
        self._reading_ws: Any = None
        self._background: set[asyncio.Task] = set()

    def _build_handlers(self) -> dict[str, Callable[[dict], None]]:
        cfg, topics = self.config, self.topics
        handlers = {
            topic: handler
            for topic, handler in (
                (cfg.odom_topic, self._on_odometry),
                (cfg.battery_topic, self._on_battery),
                (cfg.tf_static_topic, self._on_tf_static),
                (topics["camera_info_topic"], self._on_camera_info),
                (topics["depth_topic"], self._on_depth),
                (topics["color_topic"], self._on_color),
                (topics["pointcloud_topic"], self._on_pointcloud),
            )
            if topic
        }
        if self._stereo is not None:
            handlers.update(self._stereo.handlers())
        return handlers

    # ---- RobotLink -----------------------------------------------------------------------------
    def provide_map_to_odom(self, T_map_odom: Callable[[], vtf.SE3]) -> None:
        self._T_map_odom = T_map_odom

    @property
    def _publishes_map_to_odom(self) -> bool:
        return bool(self.config.map_to_odom_topic) and self._T_map_odom is not None

    def uplink(self) -> UplinkStatus:
        depth, color = self._wire["depth"], self._wire["color"]
        transport = " + ".join(p for p in (depth, f"{color} colour" if color else "") if p) or (
            "compressedDepth" if self._depth_compressed else "raw")
        return self.meter.status(transport, self.backpressure.throttle_ms if self.topics["depth_topic"] or self.topics["pointcloud_topic"] else None)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._loop = asyncio.new_event_loop()
        if self._stereo is not None:
            self._stereo.start()
        self._set_status(LinkState.CONNECTING, f"connecting to {self.config.url}")
        self._thread = threading.Thread(target=self._thread_main, name="rosbridge-link", daemon=True)
        self._thread.start()

    def send_velocity(self, command: VelocityCommand) -> None:
        ws, loop = self._ws, self._loop
        if self._closing or ws is None or loop is None or not self.connected:
            raise LinkDown(f"rosbridge link to {self.config.url} is down ({self.status.detail or self.status.state.value}); command not sent")
        if threading.current_thread() is self._thread:
            raise RuntimeError("send_velocity must not be called from the link's own thread (a listener)")
        if not self._idle.should_publish(command):
            return  # idle: the robot has had its zeros; leave the topic to other publishers
        frame = self._publish_frame(command)
        future = asyncio.run_coroutine_threadsafe(self._send_on(ws, frame, command), loop)
        try:
            future.result(timeout=self.config.send_timeout_s)
        except LinkDown:
            raise
        except Exception as exc:  # connection closed mid-send, or the send stalled
            future.cancel()
            raise LinkDown(f"rosbridge link to {self.config.url} failed to send: {exc or type(exc).__name__}") from exc

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        loop = self._loop
        if loop is not None and self._thread is not None and self._thread.is_alive():
            try:
                asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(timeout=self.config.send_timeout_s + 1.0)
            except Exception as exc:
                log.warning("rosbridge shutdown was not clean: %s", exc)
            self._thread.join(timeout=3.0)
        if self._stereo is not None:
            self._stereo.close()
        self._set_status(LinkState.CLOSED, f"was {self.config.url}")

    # ---- event loop ----------------------------------------------------------------------------
    def _thread_main(self) -> None:
        assert self._loop is not None
        asyncio.set_event_loop(self._loop)
        self._main_task = self._loop.create_task(self._main())
        try:
            self._loop.run_until_complete(self._main_task)
        except asyncio.CancelledError:
            pass  # close() cancelled a connect attempt in progress
        finally:
            self._loop.run_until_complete(self._loop.shutdown_asyncgens())
            self._loop.close()

    async def _main(self) -> None:
        cfg = self.config
        backoff = cfg.reconnect_min_s
        while not self._closing:
            reason = "connection closed"
            try:
                async with websockets.connect(
                    cfg.url,
                    open_timeout=cfg.connect_timeout_s,
                    ping_interval=cfg.ping_interval_s,
                    ping_timeout=cfg.ping_timeout_s if cfg.ping_interval_s else None,
                    max_size=int(cfg.max_message_mb * 1024 * 1024),
                    close_timeout=0.5,
                    compression=None,  # image payloads do not deflate well; spare the CPU
                ) as ws:
                    await self._session(ws)
                    backoff = cfg.reconnect_min_s
                    if ws.close_code not in (None, 1000):
                        code = " ".join(str(p) for p in (ws.close_code, ws.close_reason) if p)
                        reason = f"connection closed ({code})"
            except (OSError, asyncio.TimeoutError, websockets.exceptions.WebSocketException) as exc:
                reason = f"{type(exc).__name__}: {exc}"
            except rm.RosMessageError as exc:  # the robot refused our setup (e.g. advertise)
                reason = str(exc)
            finally:
                self._ws = None
                for future in self._pending_calls.values():
                    future.cancel()
                self._pending_calls.clear()
            if self._closing:
                break
            self._set_status(LinkState.DISCONNECTED, f"{cfg.url}: {reason}", retry_in_s=backoff)
            await asyncio.sleep(backoff)  # close() cancels this task, so no need to watch for it here
            backoff = min(backoff * 2.0, cfg.reconnect_max_s)

    async def _session(self, ws: Any) -> None:
        reader = asyncio.create_task(self._read(ws))
        watchdog: asyncio.Task | None = None
        tf_publisher: asyncio.Task | None = None
        try:
            await self._setup(ws)
            if self._closing:
                return
            self._ws = ws
            self._watchdog.reset()
            watchdog = asyncio.create_task(self._command_watchdog(ws))
            if self._publishes_map_to_odom:
                tf_publisher = asyncio.create_task(self._publish_map_to_odom(ws))
            self._set_status(LinkState.CONNECTED, f"{self.config.url} ({self._cmd_type})", reconnected=self._ever_connected)
            self._ever_connected = True
            await reader
        finally:
            self._ws = None
            reader.cancel()
            for task in (watchdog, tf_publisher):
                if task is not None:
                    task.cancel()

    async def _setup(self, ws: Any) -> None:
        cfg = self.config
        await self._resolve_cmd_type(ws)
        await self._resolve_camera_topics(ws)
        await self._resolve_depth_transport(ws)
        await ws.send(json.dumps({"op": "advertise", "topic": cfg.cmd_vel_topic, "type": self._cmd_type}))
        await ws.send(self._publish_frame(VelocityCommand.zero()))  # zero first, on every (re)connect
        self._idle.quiet()
        if self._publishes_map_to_odom:
            tf_type = ros_type("tf2_msgs", "TFMessage", self._ros_version)
            await ws.send(json.dumps({"op": "advertise", "topic": cfg.map_to_odom_topic, "type": tf_type}))
        v = self._ros_version
        heavy = {"queue_length": 1, "throttle_rate": self.backpressure.throttle_ms}
        topics = self.topics
        color_kind = "CompressedImage" if (topics["color_topic"] or "").rstrip("/").endswith("/compressed") else "Image"
        depth_kind = "CompressedImage" if self._depth_compressed else "Image"
        subscriptions = [
            (cfg.odom_topic, ros_type("nav_msgs", "Odometry", v), {}),
            (cfg.battery_topic, ros_type("sensor_msgs", "BatteryState", v), {"queue_length": 1}),
            (cfg.tf_static_topic, ros_type("tf2_msgs", "TFMessage", v), {}),
            (topics["camera_info_topic"], ros_type("sensor_msgs", "CameraInfo", v), {"queue_length": 1}),
            (topics["depth_topic"], ros_type("sensor_msgs", depth_kind, v), heavy),
            (topics["color_topic"], ros_type("sensor_msgs", color_kind, v), heavy),
            (topics["pointcloud_topic"], ros_type("sensor_msgs", "PointCloud2", v), heavy),
        ]
        if self._stereo is not None:
            subscriptions += self._stereo.subscriptions(lambda package, name: ros_type(package, name, v))
        self._camera_requests = []
        for topic, type_name, options in subscriptions:
            if not topic:
                continue
            request = {"op": "subscribe", "id": f"rf:{topic}", "topic": topic, "type": type_name, **options}
            if cfg.compression == "cbor":
                request["compression"] = "cbor"
            if options is heavy:
                self._camera_requests.append(request)
            await ws.send(json.dumps(request))

    async def _resubscribe_camera(self, ws: Any, throttle_ms: int) -> None:
        """The camera subscriptions again, under their ids, at the new throttle (rosbridge updates a
        subscription re-sent with the same id; no unsubscribe, so no frame gap)."""
        for request in self._camera_requests:
            request["throttle_rate"] = throttle_ms
            try:
                await ws.send(json.dumps(request))
            except websockets.exceptions.ConnectionClosed:
                return  # the next session subscribes at the throttle then current

    async def _resolve_depth_transport(self, ws: Any) -> None:
        """compressedDepth or raw Image for the depth topic (config `depth_transport`)."""
        topic = self.topics["depth_topic"]
        if self.config.depth_transport != "auto" or not topic:
            return
        if topic.rstrip("/").endswith("/compressedDepth"):
            self._depth_compressed = True
            return
        try:
            values = await self._call_service(ws, "/rosapi/topic_type", {"topic": topic})
            self._depth_compressed = str(values.get("type", "")).endswith("CompressedImage") if isinstance(values, dict) else False
        except (asyncio.TimeoutError, rm.RosMessageError) as exc:
            log.info("depth topic type discovery through rosapi failed (%s); subscribing %s as a raw Image", exc, topic)

    async def _resolve_cmd_type(self, ws: Any) -> None:
        cfg = self.config
        discovered = ""
        if cfg.cmd_vel_type == "auto":
            try:
                values = await self._call_service(ws, "/rosapi/topic_type", {"topic": cfg.cmd_vel_topic})
                discovered = str(values.get("type", "")) if isinstance(values, dict) else ""
            except (asyncio.TimeoutError, rm.RosMessageError) as exc:
                log.info("cmd_vel type discovery through rosapi failed (%s); using the configured fallback", exc)
        chosen = discovered or (cfg.cmd_vel_type if cfg.cmd_vel_type != "auto" else "")
        if cfg.ros_version != "auto":
            self._ros_version = int(cfg.ros_version)
        elif chosen:
            self._ros_version = 2 if "/msg/" in chosen else 1
        else:
            self._ros_version = 2
        if not chosen:
            chosen = ros_type("geometry_msgs", "TwistStamped" if cfg.twist_stamped else "Twist", self._ros_version)
        self._cmd_type = chosen
        self._stamped = chosen.endswith("TwistStamped")

    async def _resolve_camera_topics(self, ws: Any) -> None:
        """For camera topics given as lists, the first name the robot publishes (else the first)."""
        choices = {role: _candidates(getattr(self.config, role)) for role in _CAMERA_ROLES}
        if all(len(names) <= 1 for names in choices.values()):
            return
        try:
            values = await self._call_service(ws, "/rosapi/topics", {})
            existing = set(values.get("topics", [])) if isinstance(values, dict) else set()
        except (asyncio.TimeoutError, rm.RosMessageError) as exc:
            log.info("camera topic discovery through rosapi failed (%s); using the first names listed", exc)
            existing = set()
        for role, names in choices.items():
            if len(names) > 1:
                found = [n for n in names if n in existing]
                self.topics[role] = found[0] if found else names[0]
                if existing and not found:
                    log.warning("rosbridge: none of %s is published; subscribing %s", names, names[0])
                else:
                    log.info("rosbridge: %s is %s", role, self.topics[role])
        self._handlers = self._build_handlers()

    async def _call_service(self, ws: Any, service: str, args: dict) -> Any:
        call_id = f"rf:call:{next(self._call_ids)}"
        future = asyncio.get_running_loop().create_future()
        self._pending_calls[call_id] = future
        try:
            await ws.send(json.dumps({"op": "call_service", "id": call_id, "service": service, "args": args}))
            response = await asyncio.wait_for(future, timeout=self.config.service_timeout_s)
        finally:
            self._pending_calls.pop(call_id, None)
        if not response.get("result", False):
            raise rm.RosMessageError(f"service {service} failed: {response.get('values')!r}")
        return response.get("values")

    async def _read(self, ws: Any) -> None:
        self._reading_ws = ws
        try:
            async for frame in ws:
                self.handle_frame(frame)
        except websockets.exceptions.ConnectionClosed:
            pass

    def handle_frame(self, frame: str | bytes) -> None:
        """Decode one websocket frame (JSON text or CBOR binary) and act on it; bad ones are logged.

        Runs on the link's event loop; public so the benchmark measures exactly this path. Every
        frame counts towards the uplink's bytes; a camera message's whole handling (JSON/CBOR,
        base64, image decode) towards its decode cost.
        """
        started_s = time.perf_counter()
        self.meter.received(len(frame))
        topic = None
        try:
            topic = self._dispatch(rm.decode_frame(frame))
        except (rm.RosMessageError, KeyError, TypeError, ValueError, IndexError) as exc:
            self._bad(f"frame: {exc}")
        if topic is not None and topic in (self.topics["depth_topic"], self.topics["color_topic"], self.topics["pointcloud_topic"]):
            self.meter.decoded(time.perf_counter() - started_s)

    def _dispatch(self, message: dict) -> str | None:
        """Act on one operation; the topic of a publish handled (else None)."""
        op = message["op"]
        if op == "publish":
            topic = message.get("topic")
            handler = self._handlers.get(topic) if isinstance(topic, str) else None
            if handler is None:
                self._bad(f"publish on a topic we did not subscribe: {topic!r}")
                return
            msg = message.get("msg")
            if not isinstance(msg, dict):
                raise rm.RosMessageError(f"publish on {topic} carries no message object")
            try:
                handler(msg)
            except (rm.RosMessageError, KeyError, TypeError, ValueError, IndexError) as exc:
                self._bad(f"{topic}: {exc}")
            return topic
        elif op == "service_response":
            future = self._pending_calls.get(message.get("id"))
            if future is not None and not future.done():
                future.set_result(message)
        elif op == "status":
            self.status_messages.append(message)
            level = message.get("level", "info")
            log.log(logging.WARNING if level in ("warning", "error") else logging.INFO, "rosbridge %s: %s", level, message.get("msg"))
            if level == "error":
                self.events.publish(LinkEvent(time.time(), "rosbridge_error", str(message.get("msg", "")), {"id": message.get("id")}))
        else:
            self._bad(f"unknown operation {op!r}")
        return None

    def _bad(self, what: str) -> None:
        self.bad_messages += 1
        # Logged at warning the first times, then quietly: a broken publisher must not flood the log.
        log.log(logging.WARNING if self.bad_messages <= 20 else logging.DEBUG, "rosbridge: ignored bad %s", what)

    # ---- topic handlers (event-loop thread) ----------------------------------------------------
    def _on_odometry(self, msg: dict) -> None:
        self.odometry.publish(rm.odometry_from_msg(msg))

    def _on_battery(self, msg: dict) -> None:
        self.battery.publish(rm.battery_from_msg(msg))

    def _on_tf_static(self, msg: dict) -> None:
        self._tf.add(msg)

    def _mount_of(self, msg: dict, optical: bool = True) -> Any:
        """`T_base_camera` from the TF tree for a camera message's `header.frame_id` (data in optical
        axes, or body axes the link turned into optical ones), or None while the tree lacks it."""
        if self.config.tf_static_topic is None:
            return None
        frame_id = str(msg.get("header", {}).get("frame_id", ""))
        T = self._tf.mount(frame_id, optical)
        if T is not None and frame_id not in self._mounts_logged:
            self._mounts_logged.add(frame_id)
            xyz = ", ".join(f"{v:+.4f}" for v in T.translation())
            log.info("camera mount from %s: %s → %s at (%s) m", self.config.tf_static_topic, self._tf.base_frame, frame_id, xyz)
        return T

    def _on_camera_info(self, msg: dict) -> None:
        self._camera = rm.camera_from_info(msg)

    def _on_depth(self, msg: dict) -> None:
        stamp_s = rm.header_stamp_s(msg)
        self._camera_frame_arrived(stamp_s)
        if "format" in msg:  # sensor_msgs/CompressedImage: compressedDepth
            format_field = str(rm.field(msg, "format"))
            depth, scale = compressed_depth.decode(format_field, rm.as_bytes(rm.field(msg, "data")))
            fmt = compressed_depth.parse_format(format_field)
            self._wire["depth"] = f"compressedDepth {fmt.codec} ({fmt.encoding})"
        else:
            depth, scale = rm.depth_from_image(msg)
            self._wire["depth"] = f"raw {msg.get('encoding')}"
        if self._camera is None:  # normal for the first frames after (re)subscribing
            self.depth_without_camera_info += 1
            if self.depth_without_camera_info in (1, 100):
                log.info("depth frames wait for CameraInfo on %r", self.topics["camera_info_topic"])
            return
        item = (stamp_s, depth, scale, self._camera, self._mount_of(msg))
        if self.topics["color_topic"]:
            self._pairing.add_depth(stamp_s, item)
        else:
            self._emit_rgbd(item, None)

    def _on_color(self, msg: dict) -> None:
        stamp_s = rm.header_stamp_s(msg)
        if "encoding" in msg:
            color, order = rm.color_from_image(msg)
            self._wire["color"] = str(msg.get("encoding"))
        else:
            color, order = rm.color_from_compressed(msg)
            self._wire["color"] = str(msg.get("format") or "compressed").split(";")[0].strip()  # "jpeg", "rgb8; jpeg compressed bgr8"
        self._pairing.add_color(stamp_s, (color, order))

    def _camera_frame_arrived(self, stamp_s: float) -> None:
        """Meter a depth frame (or point cloud) and let back-pressure act on its age."""
        age_s = time.time() - stamp_s
        self.meter.frame(age_s)
        if not self.config.backpressure:
            return
        throttle_ms = self.backpressure.observe(age_s)
        if throttle_ms is not None and self._reading_ws is not None:
            log.info("rosbridge: camera frames %s; throttle_rate now %d ms", "queue on the uplink" if throttle_ms > self.config.throttle_ms else "arrive fresh", throttle_ms)
            task = asyncio.get_running_loop().create_task(self._resubscribe_camera(self._reading_ws, throttle_ms))
            self._background.add(task)  # held until done: the loop keeps only weak references
            task.add_done_callback(self._background.discard)

    def _emit_rgbd(self, depth_item: tuple, color_item: tuple | None) -> None:
        stamp_s, depth, scale, camera, T_base_camera = depth_item
        h, w = depth.shape
        if (camera.width, camera.height) != (w, h):
            camera = camera.scaled(w, h)  # CameraInfo at another resolution (same field of view)
        color, order = color_item if color_item is not None else (None, "rgb")
        self.rgbd.publish(RgbdFrame(stamp_s, depth, scale, camera, color, order, T_base_camera=T_base_camera))

    def _on_pointcloud(self, msg: dict) -> None:
        axes = self.config.pointcloud_axes
        if axes == "auto":
            frame_id = str(msg.get("header", {}).get("frame_id", ""))
            axes = "optical" if is_optical_frame(frame_id) else "body"
        self._camera_frame_arrived(rm.header_stamp_s(msg))
        self._wire["depth"] = "PointCloud2"
        frame = rm.points_from_pointcloud2(msg, axes)
        self.points.publish(dataclasses.replace(frame, T_base_camera=self._mount_of(msg, optical=axes == "optical")))

    # ---- commands ------------------------------------------------------------------------------
    def _publish_frame(self, command: VelocityCommand) -> str:
        msg = rm.twist_msg(command, self._stamped, self._ros_version, time.time(), self.config.cmd_frame_id)
        return json.dumps({"op": "publish", "topic": self.config.cmd_vel_topic, "msg": msg})

    async def _send_on(self, ws: Any, frame: str, command: VelocityCommand) -> None:
        if self._ws is not ws:  # the connection this command was accepted on is gone: drop it
            raise LinkDown(f"rosbridge link to {self.config.url} dropped the connection; command not sent")
        await ws.send(frame)
        self._watchdog.sent(command)

    async def _command_watchdog(self, ws: Any) -> None:
        timeout_ms = self._watchdog.timeout_ms
        if timeout_ms is None:
            return
        while True:
            await asyncio.sleep(min(0.05, timeout_ms / 4000.0))
            if self._watchdog.expired() and self._ws is ws:
                self._watchdog.reset()  # before the await: a command sent meanwhile re-arms the watch
                try:
                    await ws.send(self._publish_frame(VelocityCommand.zero()))
                except websockets.exceptions.ConnectionClosed:
                    return  # the session ends; the next one starts with zero anyway
                self._idle.quiet()
                event = self._watchdog.event()
                log.warning("rosbridge %s: %s", self.config.url, event.message)
                self.events.publish(event)

    async def _publish_map_to_odom(self, ws: Any) -> None:
        cfg = self.config
        assert self._publishes_map_to_odom and self._T_map_odom is not None
        while True:
            msg = rm.tf_message(self._T_map_odom(), cfg.map_frame, cfg.odom_frame, time.time(), self._ros_version)
            try:
                await ws.send(json.dumps({"op": "publish", "topic": cfg.map_to_odom_topic, "msg": msg}))
            except websockets.exceptions.ConnectionClosed:
                return  # the session ends; the next one advertises again
            await asyncio.sleep(1.0 / cfg.map_to_odom_rate_hz)

    async def _shutdown(self) -> None:
        ws = self._ws
        self._ws = None
        if ws is not None:
            try:
                await ws.send(self._publish_frame(VelocityCommand.zero()))
                await ws.send(json.dumps({"op": "unadvertise", "topic": self.config.cmd_vel_topic}))
                if self._publishes_map_to_odom:
                    await ws.send(json.dumps({"op": "unadvertise", "topic": self.config.map_to_odom_topic}))
                await ws.close()
            except websockets.exceptions.WebSocketException as exc:
                log.warning("could not command zero on close: %s", exc)
        if self._main_task is not None:
            self._main_task.cancel()  # also ends a connect attempt or a backoff wait
