"""Drive a ROS 2 robot over Zenoh: rmw_zenoh, or zenoh-bridge-ros2dds in front of a DDS robot.

One Zenoh session (client of a router, or a peer) carries ROS 2 CDR payloads (`rf.links.ros2_cdr`,
rosbags' typestore) on key expressions of the configured scheme (`rf.links.zenoh_keys`). Zenoh
re-establishes a lost connection itself and keeps the declarations; this link opens the session
(retrying with backoff while it cannot) and decides when *the robot* is there:
  - the session reaches a router (client) or any node (peer),
  - a liveliness token matching `liveliness_key` is alive (when configured): Zenoh drops the token
    as soon as the robot's session goes, a kill -9 included,
  - odometry is fresh (younger than `odom_timeout_s`, when configured).
The moment all hold, the link publishes zero velocity, then reports CONNECTED; only then does
`send_velocity` pass commands. When one fails it reports DISCONNECTED, refuses commands and
publishes zero once more (a robot whose odometry stalled may still hear cmd_vel). A command is bound
to the robot's presence it was accepted in: each presence is one "epoch", and a command from an
earlier epoch is dropped, never published into the next.

As with rosbridge: cmd_vel only while driving plus `idle_zero_count` zeros (`QuietWhenIdle`), the
link's own command watchdog, and with `map_to_odom_topic` the localiser's map → odom on `/tf`.
Camera: `sensor_msgs/CompressedImage` colour (JPEG/PNG) and compressedDepth (PNG or RVL), decoded on
the link's `zenoh-camera` thread (newest kept when it falls behind) and paired by stamp, with
`sensor_msgs/CameraInfo`; the mount from `/tf_static` (queried on connect as well as
subscribed with history, since a transient-local publisher sent it before we listened).

Security is Zenoh's own (TLS with a root CA and optionally a client certificate for mutual TLS,
user/password authentication), written into the session's JSON5 config.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import pathlib
import secrets
import threading
import time
from typing import Any, Callable, Literal

import viser.transforms as vtf
import zenoh
import zenoh.ext
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rf.camera import PinholeCamera
from rf.links import compressed_depth, ros2_cdr
from rf.links import ros_messages as rm
from rf.links.base import LinkDown, LinkState, RgbdFrame, RobotLink, VelocityCommand
from rf.links.color_pairing import ColorPairing
from rf.links.command_watchdog import CommandWatchdog
from rf.links.quiet_when_idle import QuietWhenIdle
from rf.links.ros_link_config import RosLinkConfig
from rf.links.tf_static import StaticTransforms
from rf.links.uplink import UplinkMeter, UplinkStatus
from rf.links.zenoh_keys import KeyScheme, TopicKeys

log = logging.getLogger(__name__)

_POLL_S = 0.02  # the supervisor's period: presence checks, the command watchdog


_TLS_FILES = ("root_ca_certificate", "connect_certificate", "connect_private_key")


class ZenohTlsConfig(BaseModel):
    """Zenoh's TLS transport (endpoints `tls/host:port`): the CA that signed the router's
    certificate, and for mutual TLS this side's certificate and key (PEM files)."""

    model_config = ConfigDict(extra="forbid")

    root_ca_certificate: pathlib.Path
    connect_certificate: pathlib.Path | None = None
    connect_private_key: pathlib.Path | None = None
    verify_name_on_connect: bool = True

    @model_validator(mode="after")
    def _pair(self) -> "ZenohTlsConfig":
        if (self.connect_certificate is None) != (self.connect_private_key is None):
            raise ValueError("tls: connect_certificate and connect_private_key go together (mutual TLS)")
        return self

    def resolved(self, base_dir: pathlib.Path) -> "ZenohTlsConfig":
        """Relative paths taken relative to the config file's folder."""
        update = {name: base_dir / path for name in _TLS_FILES if (path := getattr(self, name)) is not None and not path.is_absolute()}
        return self.model_copy(update=update)

    def checked_files(self) -> None:
        """ValueError naming a certificate or key that is not there (checked on each session open,
        so a config can be loaded, listed and validated on a machine without them)."""
        for name in _TLS_FILES:
            path = getattr(self, name)
            if path is not None and not path.is_file():
                raise ValueError(f"tls.{name}: no such file {path}")


class ZenohAuthConfig(BaseModel):
    """Zenoh user/password authentication (`usrpwd`); the password from an environment variable
    (`password_env`) keeps it out of the config file."""

    model_config = ConfigDict(extra="forbid")

    user: str = Field(min_length=1)
    password: str | None = None
    password_env: str | None = None

    @model_validator(mode="after")
    def _one_password(self) -> "ZenohAuthConfig":
        if (self.password is None) == (self.password_env is None):
            raise ValueError("auth: give exactly one of password or password_env")
        return self

    def resolved_password(self) -> str:
        if self.password is not None:
            return self.password
        value = os.environ.get(self.password_env or "")
        if not value:
            raise ValueError(f"auth.password_env: environment variable {self.password_env} is not set")
        return value


class ZenohLinkConfig(RosLinkConfig):
    """`link:` section for a ROS 2 robot reached through Zenoh."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["zenoh"] = "zenoh"
    mode: Literal["client", "peer"] = "client"
    connect: list[str] = Field(default_factory=lambda: ["tcp/localhost:7447"])  # router(s) or peers
    listen: list[str] = Field(default_factory=list)  # peer mode: where other peers may connect
    multicast_scouting: bool = False  # LAN discovery of peers/routers (off: only `connect`)
    key_scheme: KeyScheme = "ros2dds"
    namespace: str = ""  # the robot's prefix, e.g. /bot1 (the bridge's `namespace`, or the ROS namespace)
    domain_id: int = Field(0, ge=0, le=232)  # rmw_zenoh only (ROS_DOMAIN_ID)
    ros_distro: ros2_cdr.RosDistro = "humble"  # the message definitions (and type hashes) to use
    twist_stamped: bool = False  # Jazzy's TurtleBot3 takes geometry_msgs/TwistStamped
    depth_topic: str | None = None  # sensor_msgs/CompressedImage, compressedDepth (png or rvl)
    color_topic: str | None = None  # sensor_msgs/CompressedImage (JPEG or PNG)
    camera_info_topic: str | None = None  # intrinsics of the depth image
    # The robot is present while a liveliness token matching this key expression is alive (None:
    # not watched). A robot side declares one of its own (see the README), or use the tokens
    # rmw_zenoh (`@ros2_lv/<domain>/**`) or the bridge (`@/*/@ros2_lv/**`) declare.
    liveliness_key: str | None = None
    odom_timeout_s: float | None = Field(1.0, gt=0)  # odometry older than this: the robot is gone
    tls: ZenohTlsConfig | None = None
    auth: ZenohAuthConfig | None = None
    # Anything else for zenoh's session config, merged over what the fields above produce
    # (e.g. {"transport": {"link": {"tx": {"lease": 3000}}}}).
    zenoh_config: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> "ZenohLinkConfig":
        if self.depth_topic and not self.camera_info_topic:
            raise ValueError("depth_topic needs camera_info_topic (the depth image's intrinsics)")
        if self.color_topic and not self.depth_topic:
            raise ValueError("color_topic is paired with depth frames: set depth_topic too")
        if self.mode == "client" and not self.connect:
            raise ValueError("client mode needs at least one connect endpoint (the router)")
        if self.tls is None and any(e.startswith(("tls/", "quic/")) for e in self.connect + self.listen):
            raise ValueError("tls/ and quic/ endpoints need a tls: section (root_ca_certificate at least)")
        return self

    @property
    def where(self) -> str:
        return ", ".join(self.connect) or ", ".join(self.listen) or "the LAN"

    def session_config(self) -> dict[str, Any]:
        """The zenoh session config (JSON5-compatible) these settings make."""
        config: dict[str, Any] = {
            "mode": self.mode,
            "connect": {"endpoints": list(self.connect)},
            "scouting": {"multicast": {"enabled": self.multicast_scouting}},
        }
        if self.listen:
            config["listen"] = {"endpoints": list(self.listen)}
        if self.tls is not None:
            self.tls.checked_files()
            tls: dict[str, Any] = {"root_ca_certificate": str(self.tls.root_ca_certificate),
                                   "verify_name_on_connect": self.tls.verify_name_on_connect}
            if self.tls.connect_certificate is not None:
                tls.update(connect_certificate=str(self.tls.connect_certificate),
                           connect_private_key=str(self.tls.connect_private_key), enable_mtls=True)
            config["transport"] = {"link": {"tls": tls}}
        if self.auth is not None:
            auth = {"usrpwd": {"user": self.auth.user, "password": self.auth.resolved_password()}}
            config.setdefault("transport", {})["auth"] = auth
        return _merged(config, self.zenoh_config)


def _merged(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def rmw_attachment(sequence: int, stamp_ns: int, gid: bytes) -> bytes:
    """What rmw_zenoh (Jazzy and later) attaches to each sample: int64 sequence number, int64
    source timestamp, the publisher's 16-byte GID, in zenoh's own serialisation."""
    return zenoh.ext.z_serialize((zenoh.ext.Int64(sequence), zenoh.ext.Int64(stamp_ns),
                                  tuple(zenoh.ext.UInt8(b) for b in gid))).to_bytes()


class ZenohLink(RobotLink):
    def __init__(self, config: ZenohLinkConfig | None = None) -> None:
        super().__init__()
        self.config = config or ZenohLinkConfig()
        cfg = self.config
        self._keys = TopicKeys(cfg.key_scheme, cfg.namespace, cfg.domain_id, cfg.ros_distro)
        self._cmd_type = "geometry_msgs/msg/TwistStamped" if cfg.twist_stamped else "geometry_msgs/msg/Twist"
        self._lock = threading.Lock()  # session, publishers, epoch, presence
        self._wake = threading.Event()
        self._closing = False
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._declared: list[Any] = []  # subscribers, kept alive while the session is
        self._cmd_publisher: Any = None
        self._tf_publisher: Any = None
        self._tokens: set[str] = set()  # alive liveliness tokens of the robot
        self._last_odom_s: float | None = None  # monotonic arrival of the last odometry
        self._epoch = 0  # increments on every robot presence (CONNECTED)
        self._up = False
        self._ever_connected = False
        self._rmw_publishers: dict[int, tuple[int, bytes]] = {}  # id(publisher) → (last sequence number, GID)
        self._watchdog = CommandWatchdog(cfg.command_timeout_ms)
        self._idle = QuietWhenIdle(cfg.idle_zero_count)
        self._camera: PinholeCamera | None = None
        self._pairing = ColorPairing(cfg.pair_max_dt_ms / 1000.0, self._emit_rgbd)
        # Camera messages waiting for the decode thread (depth and colour alternate: a few frames).
        self._camera_queue: collections.deque[tuple[Callable[[bytes], None], bytes]] = collections.deque(maxlen=6)
        self._camera_ready = threading.Condition()
        self._decoder: threading.Thread | None = None
        self.camera_dropped = 0
        self._tf = StaticTransforms(cfg.base_frame)
        self._T_map_odom: Callable[[], vtf.SE3] | None = None
        self._next_tf_s = 0.0
        self.meter = UplinkMeter()
        self._wire = {"depth": "", "color": ""}
        self.bad_messages = 0
        self.depth_without_camera_info = 0

    # ---- RobotLink -----------------------------------------------------------------------------
    def provide_map_to_odom(self, T_map_odom: Callable[[], vtf.SE3]) -> None:
        self._T_map_odom = T_map_odom

    def uplink(self) -> UplinkStatus:
        depth, color = self._wire["depth"], self._wire["color"]
        transport = " + ".join(p for p in (depth, f"{color} colour" if color else "") if p)
        return self.meter.status(f"zenoh {transport}".strip(), None)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._set_status(LinkState.CONNECTING, f"opening a zenoh {self.config.mode} session to {self.config.where}")
        self._thread = threading.Thread(target=self._main, name="zenoh-link", daemon=True)
        self._thread.start()
        if self.config.depth_topic or self.config.color_topic:
            self._decoder = threading.Thread(target=self._decode_camera, name="zenoh-camera", daemon=True)
            self._decoder.start()

    def send_velocity(self, command: VelocityCommand) -> None:
        with self._lock:
            epoch, up = self._epoch, self._up
        if self._closing or not up or not self.connected:
            raise LinkDown(f"zenoh link to {self.config.where} is down ({self.status.detail or self.status.state.value}); command not sent")
        if not self._idle.should_publish(command):
            return  # idle: the robot has had its zeros; leave cmd_vel to other publishers
        self._publish_command(command, epoch)

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        self._wake.set()
        with self._lock:
            if self._cmd_publisher is not None:
                self._put_zero_locked("close")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_session()
        with self._camera_ready:
            self._camera_ready.notify_all()
        if self._decoder is not None:
            self._decoder.join(timeout=5.0)
        self._set_status(LinkState.CLOSED, f"was {self.config.where}")

    # ---- commands ------------------------------------------------------------------------------
    def _command_payload(self, command: VelocityCommand) -> bytes:
        msg = rm.twist_msg(command, self.config.twist_stamped, 2, time.time(), self.config.cmd_frame_id)
        return ros2_cdr.encode(self.config.ros_distro, self._cmd_type, msg)

    def _put(self, publisher: Any, payload: bytes) -> None:
        """Publish (caller holds the lock); under rmw_zenoh with the attachment its subscribers read:
        a sequence number and a GID of each publisher's own."""
        if self.config.key_scheme == "rmw_zenoh":
            sequence, gid = self._rmw_publishers.get(id(publisher), (0, secrets.token_bytes(16)))
            self._rmw_publishers[id(publisher)] = (sequence + 1, gid)
            publisher.put(payload, attachment=rmw_attachment(sequence + 1, time.time_ns(), gid))
        else:
            publisher.put(payload)

    def _publish_command(self, command: VelocityCommand, epoch: int) -> None:
        payload = self._command_payload(command)
        with self._lock:  # the epoch check and the put as one: no command crosses into the next presence
            if self._epoch != epoch or not self._up or self._cmd_publisher is None:
                raise LinkDown(f"zenoh link to {self.config.where}: the robot went away; command not sent")
            try:
                self._put(self._cmd_publisher, payload)
            except zenoh.ZError as exc:
                raise LinkDown(f"zenoh link to {self.config.where} failed to send: {exc}") from exc
            self._watchdog.sent(command)

    def _put_zero_locked(self, why: str) -> None:
        """Zero velocity now (caller holds the lock); the link's own stops bypass `QuietWhenIdle`."""
        try:
            self._put(self._cmd_publisher, self._command_payload(VelocityCommand.zero()))
        except zenoh.ZError as exc:
            log.warning("zenoh: could not command zero (%s): %s", why, exc)
        self._idle.quiet()
        self._watchdog.reset()

    # ---- the supervisor thread -----------------------------------------------------------------
    def _main(self) -> None:
        cfg = self.config
        backoff = cfg.reconnect_min_s
        while not self._closing:
            try:
                self._open_session()
                break
            except (zenoh.ZError, ValueError, OSError) as exc:
                self._close_session()
                self._set_status(LinkState.DISCONNECTED, f"zenoh session to {cfg.where} could not open: {exc}", retry_in_s=backoff)
                self._wake.wait(backoff)
                backoff = min(backoff * 2.0, cfg.reconnect_max_s)
        failed = ""  # the last pass's error, logged once per kind rather than at the poll rate
        while not self._closing:
            try:
                self._supervise()
                failed = ""
            except Exception as exc:  # e.g. the localiser's map → odom raised: the watchdog must go on
                if repr(exc) != failed:
                    log.exception("zenoh %s: supervisor pass failed; continuing", cfg.where)
                failed = repr(exc)
            self._wake.wait(_POLL_S)
            self._wake.clear()

    def _open_session(self) -> None:
        cfg = self.config
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg.session_config())))
        with self._lock:
            self._session = session
            self._cmd_publisher = session.declare_publisher(
                self._keys.publish_key(cfg.cmd_vel_topic, self._cmd_type),
                congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
            if cfg.map_to_odom_topic:
                self._tf_publisher = session.declare_publisher(self._keys.publish_key(cfg.map_to_odom_topic, "tf2_msgs/msg/TFMessage"))
        topics: list[tuple[str | None, str, Callable[[dict], None]]] = [
            (cfg.odom_topic, "nav_msgs/msg/Odometry", self._on_odometry),
            (cfg.battery_topic, "sensor_msgs/msg/BatteryState", lambda m: self.battery.publish(rm.battery_from_msg(m))),
            (cfg.camera_info_topic, "sensor_msgs/msg/CameraInfo", self._on_camera_info),
            (cfg.depth_topic, "sensor_msgs/msg/CompressedImage", self._on_depth),
            (cfg.color_topic, "sensor_msgs/msg/CompressedImage", self._on_color),
        ]
        for topic, ros_type, handler in topics:
            if topic:
                key = self._keys.subscribe_key(topic, ros_type)
                self._declared.append(session.declare_subscriber(key, self._handler(topic, ros_type, handler)))
        if cfg.tf_static_topic:
            # Transient local: rmw_zenoh keeps it in an advanced publisher's cache, which an advanced
            # subscriber's history reaches (late publishers too); the bridge's publication cache
            # answers the query in _query_tf_static.
            tf_type = "tf2_msgs/msg/TFMessage"
            self._declared.append(zenoh.ext.declare_advanced_subscriber(
                session, self._keys.subscribe_key(cfg.tf_static_topic, tf_type), self._handler(cfg.tf_static_topic, tf_type, self._tf.add),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True)))
        if cfg.liveliness_key:
            self._declared.append(session.liveliness().declare_subscriber(cfg.liveliness_key, self._on_token, history=True))
        self._query_tf_static()
        self._set_status(LinkState.CONNECTING, f"zenoh session open ({cfg.mode}, {cfg.where}); waiting for the robot: {self._missing()}")

    def _query_tf_static(self) -> None:
        """Ask for the robot's latched `/tf_static` (a publication cache, as the bridge keeps, answers)."""
        if not self.config.tf_static_topic or self._session is None:
            return
        handler = self._handler(self.config.tf_static_topic, "tf2_msgs/msg/TFMessage", self._tf.add)

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                handler(reply.ok)

        try:
            self._session.get(self._keys.subscribe_key(self.config.tf_static_topic, "tf2_msgs/msg/TFMessage"), on_reply, timeout=2.0)
        except zenoh.ZError as exc:
            log.info("zenoh: /tf_static query failed (%s); waiting for it to be published", exc)

    def _close_session(self) -> None:
        with self._lock:
            session, self._session = self._session, None
            declared, self._declared = self._declared, []
            self._cmd_publisher = self._tf_publisher = None
            self._rmw_publishers.clear()  # a next session's publishers (ids reused) start at 1 with GIDs of their own
            self._up = False
        try:
            # Subscribers first: their Python callbacks must not be running when the session (or,
            # later, the interpreter) goes; zenoh-python aborts the process if one runs at exit.
            for entity in declared:
                entity.undeclare()
            if session is not None:
                session.close()
        except zenoh.ZError as exc:
            log.warning("zenoh session close was not clean: %s", exc)

    def _reachable(self) -> bool:
        info = self._session.info
        return bool(list(info.routers_zid())) or (self.config.mode == "peer" and bool(list(info.peers_zid())))

    def _missing(self) -> str:
        """Why the robot is not (or no longer) there; "" when it is."""
        cfg = self.config
        if self._session is None:
            return "no session"
        if not self._reachable():
            return f"no {'router' if cfg.mode == 'client' else 'peer or router'} reachable at {cfg.where}"
        if cfg.liveliness_key and not self._tokens:
            return f"no liveliness token on {cfg.liveliness_key}"
        if cfg.odom_topic and cfg.odom_timeout_s is not None:
            if self._last_odom_s is None:
                return f"no odometry on {cfg.odom_topic} yet"
            age_s = time.monotonic() - self._last_odom_s
            if age_s > cfg.odom_timeout_s:
                return f"odometry on {cfg.odom_topic} stale for {age_s:.1f} s"
        return ""

    def _supervise(self) -> None:
        """One pass: presence transitions (zero first on each), the command watchdog, map → odom."""
        cfg = self.config
        event = None
        with self._lock:
            if self._session is None or self._closing:
                return
            missing = self._missing()
            if not missing and not self._up:
                self._put_zero_locked("connect")  # zero first, on every (re)connect
                self._epoch += 1
                self._up = True
                became = (LinkState.CONNECTED, f"{cfg.where} ({cfg.key_scheme}, {self._cmd_type})")
            elif missing and self._up:
                self._up = False
                self._epoch += 1
                self._put_zero_locked("robot gone")  # if it still hears cmd_vel, it stops
                became = (LinkState.DISCONNECTED, f"{cfg.where}: {missing}")
            else:
                became = None
            if self._up and self._watchdog.expired():
                self._put_zero_locked("command timeout")
                event = self._watchdog.event()
            tf_due = self._up and self._tf_publisher is not None and self._T_map_odom is not None and time.monotonic() >= self._next_tf_s
        if became is not None:
            state, detail = became
            reconnected = state is LinkState.CONNECTED and self._ever_connected
            self._ever_connected |= state is LinkState.CONNECTED
            self._set_status(state, detail, reconnected=reconnected)
        if event is not None:
            log.warning("zenoh %s: %s", cfg.where, event.message)
            self.events.publish(event)
        if tf_due:
            self._publish_map_to_odom()

    def _publish_map_to_odom(self) -> None:
        cfg = self.config
        assert self._T_map_odom is not None
        self._next_tf_s = time.monotonic() + 1.0 / cfg.map_to_odom_rate_hz
        msg = rm.tf_message(self._T_map_odom(), cfg.map_frame, cfg.odom_frame, time.time(), 2)
        payload = ros2_cdr.encode(cfg.ros_distro, "tf2_msgs/msg/TFMessage", msg)
        with self._lock:
            if self._tf_publisher is not None:
                self._put(self._tf_publisher, payload)

    # ---- incoming samples (zenoh's threads) ----------------------------------------------------
    def _handler(self, topic: str, ros_type: str, handle: Callable[[dict], Any]) -> Callable[[Any], None]:
        """A subscriber callback: small messages are decoded on zenoh's thread, camera messages are
        queued for the link's decode thread, so a 10-20 ms image decode never holds up zenoh's
        delivery of odometry and liveliness."""
        camera = topic in (self.config.depth_topic, self.config.color_topic)

        def decode(payload: bytes) -> None:
            started_s = time.perf_counter()
            try:
                handle(ros2_cdr.decode(self.config.ros_distro, ros_type, payload))
            except (rm.RosMessageError, KeyError, TypeError, ValueError, IndexError) as exc:
                self._bad(f"{topic}: {exc}")
                return
            if camera:
                self.meter.decoded(time.perf_counter() - started_s)

        def on_sample(sample: Any) -> None:
            payload = sample.payload.to_bytes()
            self.meter.received(len(payload))
            if not camera:
                decode(payload)
                return
            with self._camera_ready:
                if len(self._camera_queue) == self._camera_queue.maxlen:
                    self.camera_dropped += 1  # the decoder is behind: the oldest goes
                self._camera_queue.append((decode, payload))
                self._camera_ready.notify()

        return on_sample

    def _decode_camera(self) -> None:
        """The link's decode thread: camera messages in arrival order, newest kept when behind."""
        while True:
            with self._camera_ready:
                while not self._camera_queue and not self._closing:
                    self._camera_ready.wait(0.5)
                if self._closing:
                    return
                decode, payload = self._camera_queue.popleft()
            decode(payload)

    def _bad(self, what: str) -> None:
        self.bad_messages += 1
        log.log(logging.WARNING if self.bad_messages <= 20 else logging.DEBUG, "zenoh: ignored bad message on %s", what)

    def _on_token(self, sample: Any) -> None:
        key = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._tokens.add(key)
            else:
                self._tokens.discard(key)
        self._wake.set()  # react now, not at the next poll

    def _on_odometry(self, msg: dict) -> None:
        odometry = rm.odometry_from_msg(msg)
        first = self._last_odom_s is None
        self._last_odom_s = time.monotonic()
        if first:
            self._wake.set()
        self.odometry.publish(odometry)

    def _on_camera_info(self, msg: dict) -> None:
        self._camera = rm.camera_from_info(msg)

    def _mount_of(self, msg: dict) -> vtf.SE3 | None:
        if self.config.tf_static_topic is None:
            return None
        return self._tf.mount(str(msg["header"]["frame_id"]), True)

    def _on_depth(self, msg: dict) -> None:
        stamp_s = rm.header_stamp_s(msg)
        self.meter.frame(time.time() - stamp_s)
        format_field = str(rm.field(msg, "format"))
        depth, scale = compressed_depth.decode(format_field, rm.as_bytes(rm.field(msg, "data")))
        fmt = compressed_depth.parse_format(format_field)
        self._wire["depth"] = f"compressedDepth {fmt.codec} ({fmt.encoding})"
        camera = self._camera
        if camera is None:  # normal for the first frames after connecting
            self.depth_without_camera_info += 1
            if self.depth_without_camera_info in (1, 100):
                log.info("zenoh: depth frames wait for CameraInfo on %r", self.config.camera_info_topic)
            return
        item = (stamp_s, depth, scale, camera, self._mount_of(msg))
        if self.config.color_topic:
            self._pairing.add_depth(stamp_s, item)
        else:
            self._emit_rgbd(item, None)

    def _on_color(self, msg: dict) -> None:
        color, order = rm.color_from_compressed(msg)
        self._wire["color"] = str(msg.get("format") or "compressed").split(";")[0].strip()
        self._pairing.add_color(rm.header_stamp_s(msg), (color, order))

    def _emit_rgbd(self, depth_item: tuple, color_item: tuple | None) -> None:
        stamp_s, depth, scale, camera, T_base_camera = depth_item
        h, w = depth.shape
        if (camera.width, camera.height) != (w, h):
            camera = camera.scaled(w, h)  # CameraInfo at another resolution (same field of view)
        color, order = color_item if color_item is not None else (None, "rgb")
        self.rgbd.publish(RgbdFrame(stamp_s, depth, scale, camera, color, order, T_base_camera=T_base_camera))
