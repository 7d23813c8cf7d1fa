"""Drive a TurtleBot3 straight through its OpenCR board on USB serial (no ROS on the robot).

DYNAMIXEL Protocol 2.0 to device 200 (see `rf.links.dynamixel`), the control table of ROBOTIS's
turtlebot3_node (`control_table.hpp`):
- PING must answer model number 0x5000, else the link refuses the port;
- torque enable (149) on connect; heartbeat (19) rewritten with an incrementing value every
  `heartbeat_ms` — the board zeroes its wheels when it stops changing for 500 ms, so a dead link
  (or a dead process) stops the robot by itself;
- velocity: six i32 at 150 (linear x,y,z, angular x,y,z) in 0.01 m/s and 0.01 rad/s, rounded half
  away from zero (see `to_centi_units`);
- state: one READ of 10..181 at `read_hz` (millis, battery, IMU, wheel velocities and positions),
  turned into odometry by `DiffDriveOdometry`.

One I/O thread owns the port; `send_velocity` runs its transaction on the caller's thread under the
same lock, so each request is matched with its own reply (half-duplex, one at a time).
"""

from __future__ import annotations

import logging
import math
import struct
import termios
import threading
import time
from typing import Literal

import numpy as np
import serial
import viser.transforms as vtf
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rf.frames import yaw_of
from rf.links import dynamixel as dxl
from rf.links.base import BatteryState, LinkDown, LinkEvent, LinkState, RobotLink, VelocityCommand
from rf.links.command_watchdog import CommandWatchdog
from rf.links.diff_drive_odometry import DiffDriveOdometry

log = logging.getLogger(__name__)

DEVICE_ID = 200
MODEL_NUMBER = 0x5000
ADDR_HEARTBEAT = 19
ADDR_TORQUE_ENABLE = 149
ADDR_CMD_VELOCITY = 150
STATE_ADDRESS = 10
STATE_LENGTH = 172  # 10..181: millis through profile acceleration
# Offsets inside the state block (control-table address − STATE_ADDRESS).
_MILLIS = 10 - STATE_ADDRESS
_BATTERY_VOLTAGE = 42 - STATE_ADDRESS
_IMU_ORIENTATION = 96 - STATE_ADDRESS
_PRESENT_POSITION = 136 - STATE_ADDRESS
_I32_MAX = 2**31 - 1
# What a vanished or broken serial device raises (termios.error is not an OSError).
_PORT_ERRORS = (serial.SerialException, OSError, termios.error)


class OpencrLinkConfig(BaseModel):
    """`link:` section for an OpenCR board on USB serial."""

    model_config = ConfigDict(extra="forbid")

    type: Literal["opencr"] = "opencr"
    port: str = "/dev/ttyACM0"
    baudrate: int = Field(1_000_000, gt=0)
    odometry_yaw: Literal["imu", "wheels"] = "imu"
    read_hz: float = Field(20.0, gt=0, le=200)
    heartbeat_ms: int = Field(100, gt=0, lt=500)  # must beat well inside the board's 500 ms
    # The board answers in about a millisecond; the slack is for a loaded host's scheduler.
    response_timeout_ms: int = Field(100, gt=0)
    failures_before_down: int = Field(5, ge=1)  # consecutive unanswered requests that mean "gone"
    reconnect_min_s: float = Field(0.2, gt=0)
    reconnect_max_s: float = Field(3.0, gt=0)
    battery_period_s: float = Field(1.0, gt=0)
    # Defence in depth under the arbiter: a moving command not renewed for this long is replaced by
    # zero (the heartbeat alone only stops the robot when this process dies). None disables.
    command_timeout_ms: int | None = Field(500, gt=0)

    @model_validator(mode="after")
    def _backoff_order(self) -> "OpencrLinkConfig":
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        return self


class OpencrError(RuntimeError):
    """The serial port or the device on it is not a working OpenCR."""


def to_centi_units(value: float) -> int:
    """A velocity in m/s or rad/s as the board's 0.01 units, rounded half away from zero.

    0.0149 → 1, 0.015 → 2, −0.015 → −2. The 1e-9 guard makes decimal halves written by a person
    (0.145) round up although their binary value sits a hair below the half.
    """
    if not math.isfinite(value):
        raise ValueError(f"velocity must be finite, not {value!r}")
    magnitude = math.floor(abs(value) * 100.0 + 0.5 + 1e-9)
    return int(math.copysign(min(magnitude, _I32_MAX), value))


def velocity_block(command: VelocityCommand) -> bytes:
    """The 24-byte cmd-velocity block: linear x, y, z and angular x, y, z as little-endian i32."""
    return struct.pack("<6i", to_centi_units(command.linear_mps), 0, 0, 0, 0, to_centi_units(command.angular_rps))


def imu_yaw_rad(wxyz: np.ndarray) -> float | None:
    """Heading of the IMU's (4,) wxyz orientation; None for a zero or non-finite quaternion."""
    q = np.asarray(wxyz, dtype=np.float64)
    if not (np.all(np.isfinite(q)) and q @ q > 1e-12):
        return None
    return yaw_of(vtf.SE3.from_rotation_and_translation(vtf.SO3(q), np.zeros(3)))


class _Timeout(Exception):
    """One request went unanswered (or its reply was corrupted)."""


class OpencrLink(RobotLink):
    def __init__(self, config: OpencrLinkConfig | None = None) -> None:
        super().__init__()
        self.config = config or OpencrLinkConfig()
        self._io_lock = threading.Lock()  # one transaction on the port at a time
        self._port: serial.Serial | None = None
        self._parser = dxl.PacketParser()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._odometry = DiffDriveOdometry()
        self._heartbeat = 0
        self._failures = 0
        self._ever_connected = False
        self.timeouts = 0  # unanswered requests since start (replies lost or corrupted)
        self._watchdog = CommandWatchdog(self.config.command_timeout_ms)

    @property
    def crc_errors(self) -> int:
        return self._parser.crc_errors

    # ---- RobotLink -----------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._set_status(LinkState.CONNECTING, f"opening {self.config.port}")
        self._thread = threading.Thread(target=self._run, name="opencr-link", daemon=True)
        self._thread.start()

    def send_velocity(self, command: VelocityCommand) -> None:
        block = velocity_block(command)  # bad numbers fail here, before touching the port
        if not self.connected:
            raise LinkDown(f"OpenCR on {self.config.port} is not connected ({self.status.detail or self.status.state.value})")
        try:
            self._transact(dxl.encode_write(DEVICE_ID, ADDR_CMD_VELOCITY, block))
            self._watchdog.sent(command)
        except _Timeout:
            pass  # counted; the board keeps its last command only until the next one or the heartbeat stop
        except OpencrError as exc:
            log.warning("velocity write refused: %s", exc)
        except _PORT_ERRORS as exc:
            self._lost(exc)
            raise LinkDown(f"OpenCR on {self.config.port} vanished: {exc}") from exc

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self.connected:
            try:
                self._transact(dxl.encode_write(DEVICE_ID, ADDR_CMD_VELOCITY, bytes(24)))
            except Exception as exc:  # closing must finish; the stopped heartbeat stops the wheels anyway
                log.warning("could not command zero on close: %s", exc)
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_port()
        self._set_status(LinkState.CLOSED, f"was {self.config.port}")

    # ---- I/O thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        backoff = self.config.reconnect_min_s
        while not self._stop.is_set():
            try:
                self._connect()
            except (OpencrError, _Timeout, *_PORT_ERRORS) as exc:
                self._close_port()
                detail = str(exc) if not isinstance(exc, _Timeout) else f"no answer from {self.config.port}"
                if self.status.state is not LinkState.DISCONNECTED or self.status.detail != detail:
                    self._set_status(LinkState.DISCONNECTED, detail)
                if self._stop.wait(backoff):
                    return
                backoff = min(backoff * 2, self.config.reconnect_max_s)
                continue
            backoff = self.config.reconnect_min_s
            self._serve()

    def _connect(self) -> None:
        cfg = self.config
        with self._io_lock:
            # A short read timeout; `_transact` loops on it until its own deadline.
            self._port = serial.Serial(cfg.port, cfg.baudrate, timeout=0.002, write_timeout=0.5)
            self._parser.clear()
        try:
            reply = self._transact(dxl.encode_ping(DEVICE_ID))
        except _Timeout:
            raise OpencrError(f"{cfg.port}: no device {DEVICE_ID} answers PING (is this an OpenCR with TurtleBot3 firmware?)")
        if len(reply.params) < 2:
            raise OpencrError(f"{cfg.port}: PING reply without a model number")
        (model,) = struct.unpack_from("<H", reply.params)
        if model != MODEL_NUMBER:
            message = f"{cfg.port}: device {DEVICE_ID} is model 0x{model:04x}, not an OpenCR (0x{MODEL_NUMBER:04x}); refusing to drive it"
            if self.status.detail != message:  # tell once, not on every retry
                self.events.publish(LinkEvent(time.time(), "refused", message, {"port": cfg.port, "model_number": model}))
            raise OpencrError(message)
        self._write(ADDR_TORQUE_ENABLE, b"\x01")
        self._beat()
        self._write(ADDR_CMD_VELOCITY, bytes(24))  # zero first, on every (re)connect
        self._watchdog.reset()
        self._odometry.reset_reference()
        self._failures = 0
        self._set_status(LinkState.CONNECTED, f"{cfg.port} model 0x{model:04x}", reconnected=self._ever_connected)
        self._ever_connected = True

    def _serve(self) -> None:
        cfg = self.config
        next_beat = next_read = time.monotonic()
        last_battery = -math.inf
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                if now >= next_beat:
                    next_beat = now + cfg.heartbeat_ms / 1000.0
                    self._beat()
                if now >= next_read:
                    next_read = now + 1.0 / cfg.read_hz
                    last_battery = self._read_state(last_battery)
                self._stop_stale_command(now)
            except _Timeout:
                if self._failures >= cfg.failures_before_down:
                    self._lost(OpencrError(f"{cfg.port}: {self._failures} requests in a row went unanswered"))
            except OpencrError as exc:  # the board answered with an error byte: report, keep going
                log.warning("%s", exc)
            except _PORT_ERRORS as exc:
                self._lost(exc)
            if not self.connected:
                self._close_port()
                return
            self._stop.wait(max(0.0, min(next_beat, next_read) - time.monotonic()))

    def _stop_stale_command(self, now: float) -> None:
        if not self._watchdog.expired(now):
            return
        self._write(ADDR_CMD_VELOCITY, bytes(24))  # an unanswered write leaves the watch armed: retried
        self._watchdog.reset()
        event = self._watchdog.event()
        log.warning("%s: %s", self.config.port, event.message)
        self.events.publish(event)

    def _beat(self) -> None:
        self._heartbeat = (self._heartbeat + 1) & 0xFF
        self._write(ADDR_HEARTBEAT, bytes([self._heartbeat]))

    def _read_state(self, last_battery: float) -> float:
        t0 = time.time()
        reply = self._transact(dxl.encode_read(DEVICE_ID, STATE_ADDRESS, STATE_LENGTH))
        stamp_s = (t0 + time.time()) / 2.0  # the board sampled somewhere inside the round trip
        block = reply.params
        if len(block) != STATE_LENGTH:
            log.warning("state read returned %d bytes, expected %d; ignored", len(block), STATE_LENGTH)
            return last_battery
        ticks_left, ticks_right = struct.unpack_from("<2i", block, _PRESENT_POSITION)
        yaw = None
        if self.config.odometry_yaw == "imu":
            yaw = imu_yaw_rad(np.frombuffer(block, "<f4", 4, _IMU_ORIENTATION))  # None: this step from the wheels
        self.odometry.publish(self._odometry.update(stamp_s, ticks_left, ticks_right, yaw))
        if stamp_s - last_battery >= self.config.battery_period_s:
            (centivolts,) = struct.unpack_from("<i", block, _BATTERY_VOLTAGE)
            self.battery.publish(BatteryState(stamp_s, centivolts / 100.0))
            return stamp_s
        return last_battery

    # ---- transactions --------------------------------------------------------------------------
    def _write(self, address: int, data: bytes) -> None:
        self._transact(dxl.encode_write(DEVICE_ID, address, data))

    def _transact(self, request: bytes) -> dxl.Packet:
        """Send one instruction and wait for device 200's status reply; raise `_Timeout` if none."""
        with self._io_lock:
            port = self._port
            if port is None:
                raise serial.SerialException(f"{self.config.port} is not open")
            port.reset_input_buffer()  # stale bytes (a late reply to an earlier request) must not match this one
            self._parser.clear()
            port.write(request)
            deadline = time.monotonic() + self.config.response_timeout_ms / 1000.0
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self._failures += 1
                    self.timeouts += 1
                    raise _Timeout()
                data = port.read(max(1, port.in_waiting))
                for packet in self._parser.feed(data):
                    if packet.is_status and packet.device_id == DEVICE_ID:
                        self._failures = 0
                        if packet.error:
                            raise OpencrError(f"{self.config.port}: device {DEVICE_ID} reports {packet.error_text()}")
                        return packet

    def _lost(self, exc: BaseException) -> None:
        if self.status.state is LinkState.CONNECTED:
            self._set_status(LinkState.DISCONNECTED, f"{self.config.port} lost: {exc}")

    def _close_port(self) -> None:
        with self._io_lock:
            if self._port is not None:
                try:
                    self._port.close()
                except _PORT_ERRORS:
                    pass
                self._port = None
