"""The one interface behind which every robot link sits: simulator, rosbridge, OpenCR serial.

A link runs its own I/O (threads or an event loop of its own) and calls the registered listeners
from that context; listeners must be quick and thread-safe (hand heavy work to another thread).
All stamps are seconds on the `time.time()` clock — ROS stamps on a real robot are on it too — and
mean *capture* time, not arrival time.
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import logging
import threading
from typing import Callable, Generic, TypeVar

import numpy as np
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.links.uplink import UplinkStatus

log = logging.getLogger(__name__)


class LinkDown(RuntimeError):
    """A command was refused because the link to the robot is not connected."""


class LinkState(str, enum.Enum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    CLOSED = "closed"


@dataclasses.dataclass(frozen=True)
class LinkStatus:
    state: LinkState
    detail: str = ""
    reconnects: int = 0  # completed reconnections since start


@dataclasses.dataclass(frozen=True)
class VelocityCommand:
    """Body-frame twist for a differential-drive base (REP-103: +x forward, +z counter-clockwise)."""

    linear_mps: float
    angular_rps: float

    @staticmethod
    def zero() -> "VelocityCommand":
        return VelocityCommand(0.0, 0.0)

    @property
    def is_zero(self) -> bool:
        return self.linear_mps == 0.0 and self.angular_rps == 0.0


@dataclasses.dataclass(frozen=True)
class Odometry:
    """Pose of base_footprint in the odom frame at `stamp_s`, and the body twist."""

    stamp_s: float
    T_odom_base: vtf.SE3
    linear_mps: float = 0.0
    angular_rps: float = 0.0


@dataclasses.dataclass(frozen=True)
class BatteryState:
    stamp_s: float
    voltage_v: float
    percentage: float | None = None  # 0..1 when the robot reports it


@dataclasses.dataclass(frozen=True)
class RgbdFrame:
    """One depth image (and optional colour) from the robot's camera.

    depth:        (H, W) uint16 (scaled by `depth_scale_m`) or float32 metres; 0/NaN/inf = no reading.
    depth_scale_m: metres per depth unit (0.001 for millimetres, 1/5000 for TUM, 1.0 for float32).
    color:        (h, w, 3) uint8 or None; may have another resolution than depth (same field of view).
    color_order:  "rgb" or "bgr".
    camera:       intrinsics of the depth image.
    T_world_camera: set when the camera tracks itself (the paper's ZED setup); otherwise the
                  fusion pipeline places the frame with the odometry at `stamp_s`.
    T_base_camera: the mount the robot reports for this frame (its TF tree); None: the configured
                  `robot.camera_mount`.
    """

    stamp_s: float
    depth: np.ndarray
    depth_scale_m: float
    camera: PinholeCamera
    color: np.ndarray | None = None
    color_order: str = "rgb"
    T_world_camera: vtf.SE3 | None = None
    T_base_camera: vtf.SE3 | None = None


@dataclasses.dataclass(frozen=True)
class PointCloudFrame:
    """Points already in the camera optical frame (a `sensor_msgs/PointCloud2`)."""

    stamp_s: float
    points_camera: np.ndarray  # (N, 3) float32 metres
    colors: np.ndarray | None = None  # (N, 3) uint8 RGB
    T_world_camera: vtf.SE3 | None = None
    T_base_camera: vtf.SE3 | None = None  # as in RgbdFrame


@dataclasses.dataclass(frozen=True)
class LinkEvent:
    """Something that happened on the robot worth telling the operator (collision, goal, fault)."""

    stamp_s: float
    kind: str
    message: str
    data: dict = dataclasses.field(default_factory=dict)


T = TypeVar("T")


class Topic(Generic[T]):
    """A tiny thread-safe publish/subscribe point; one bad listener cannot break the link."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._listeners: list[Callable[[T], None]] = []
        self._lock = threading.Lock()

    def subscribe(self, listener: Callable[[T], None]) -> Callable[[], None]:
        """Add a listener; returns a function that removes it."""
        with self._lock:
            self._listeners.append(listener)

        def unsubscribe() -> None:
            with self._lock:
                if listener in self._listeners:
                    self._listeners.remove(listener)

        return unsubscribe

    def publish(self, value: T) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for listener in listeners:
            try:
                listener(value)
            except Exception:  # a listener's bug must not stop the robot's I/O thread
                log.exception("listener of %s failed", self.name)


class RobotLink(abc.ABC):
    """A connection to one robot. Start it, command it, listen to it, close it.

    Safety contract for every implementation:
    - `send_velocity` raises `LinkDown` (with a message saying why) while not connected; nothing is
      queued for later.
    - On every (re)connect and on `close()` the link commands zero velocity first.
    - The link never repeats a command on its own: the `TeleopArbiter` above it sends at a fixed
      rate and sends zero when input goes stale.
    """

    def __init__(self) -> None:
        self.odometry: Topic[Odometry] = Topic("odometry")
        self.rgbd: Topic[RgbdFrame] = Topic("rgbd")
        self.points: Topic[PointCloudFrame] = Topic("points")
        self.battery: Topic[BatteryState] = Topic("battery")
        self.status_changed: Topic[LinkStatus] = Topic("status")
        self.events: Topic[LinkEvent] = Topic("events")
        self._status = LinkStatus(LinkState.CONNECTING)
        self._status_lock = threading.Lock()
        self._logged: tuple[LinkState, str] | None = None  # (state, detail) of the last INFO line

    @property
    def status(self) -> LinkStatus:
        with self._status_lock:
            return self._status

    def _set_status(self, state: LinkState, detail: str = "", reconnected: bool = False,
                    retry_in_s: float | None = None) -> None:
        """Publish the link's state. `retry_in_s`: the wait before the next attempt, shown in the
        status; a retry that ends in the same state for the same reason is logged at DEBUG only, so
        a robot that stays unreachable is one INFO line, then one per change, not one per attempt."""
        shown = detail if retry_in_s is None else f"{detail}; retrying in {retry_in_s:.2f} s"
        with self._status_lock:
            reconnects = self._status.reconnects + (1 if reconnected else 0)
            self._status = LinkStatus(state, shown, reconnects)
            status = self._status
            repeated = self._logged == (state, detail)
            self._logged = (state, detail)
        log.log(logging.DEBUG if repeated else logging.INFO, "link %s: %s%s", type(self).__name__, state.value,
                f" ({shown})" if shown else "")
        self.status_changed.publish(status)

    @property
    def connected(self) -> bool:
        return self.status.state is LinkState.CONNECTED

    @property
    def drive_refusal(self) -> str | None:
        """Why this link takes no drive input at all (a replayed recording), else None."""
        return None

    def uplink(self) -> UplinkStatus | None:
        """The robot → server camera stream as measured: Mbit/s, frame rate and age, transport;
        None for a link that carries no camera stream it could measure."""
        return None

    def provide_map_to_odom(self, T_map_odom: Callable[[], vtf.SE3]) -> None:
        """Where the localiser's map → odom correction (REP-105) can be read, for a link whose robot
        keeps a TF tree of its own (rosbridge publishes it when configured). Others have no use for it."""

    @abc.abstractmethod
    def start(self) -> None:
        """Begin connecting (returns at once; the status tells when the robot is there)."""

    @abc.abstractmethod
    def send_velocity(self, command: VelocityCommand) -> None:
        """Hand one command to the robot now; raises `LinkDown` while disconnected."""

    @abc.abstractmethod
    def close(self) -> None:
        """Command zero, then stop all I/O. Idempotent."""
