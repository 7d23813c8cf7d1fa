"""A simulated TurtleBot3 OpenCR board on a pseudo-terminal (test peer, not product code).

It answers DYNAMIXEL Protocol 2.0 PING/READ/WRITE as device 200 with the turtlebot3_node control
table, integrates the commanded velocity into motion (clamped like the firmware), updates the wheel
encoders, IMU orientation and present velocities, and stops the wheels when the heartbeat has not
changed for 500 ms — like the real board. The serial device appears at a symlink path the caller
chooses, so a test can "unplug" the board and plug a new one in at the same path.

Run it by hand:  python -m tests.peers.opencr_board --path /tmp/opencr   (then point the link at it)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import select
import signal
import struct
import sys
import threading
import time
import tty

from rf.links import dynamixel as dxl

DEVICE_ID = 200
MODEL_NUMBER = 0x5000
FIRMWARE_VERSION = 0x02
TABLE_BYTES = 512

ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE_VERSION = 6
ADDR_ID = 7
ADDR_MILLIS = 10
ADDR_DEVICE_READY = 17
ADDR_HEARTBEAT = 19
ADDR_BATTERY_VOLTAGE = 42
ADDR_BATTERY_PERCENTAGE = 46
ADDR_IMU_ANGULAR_VELOCITY_Z = 68
ADDR_IMU_ORIENTATION_W = 96
ADDR_PRESENT_VELOCITY_LEFT = 128
ADDR_PRESENT_POSITION_LEFT = 136
ADDR_TORQUE_ENABLE = 149
ADDR_CMD_VELOCITY = 150
ADDR_PROFILE_ACCELERATION = 174

# Byte ranges a host may write (everything else is read-only, as on the real board).
WRITABLE = [(19, 20), (20, 24), (50, 51), (59, 60), (149, 150), (150, 174), (174, 182)]

MAX_LINEAR_MPS = 0.21
MAX_ANGULAR_RPS = 2.63
WHEEL_RADIUS_M = 0.033
WHEEL_SEPARATION_M = 0.160
TICKS_PER_REV = 4096
RPM_PER_UNIT = 0.229
HEARTBEAT_TIMEOUT_S = 0.5


@dataclasses.dataclass
class GroundTruth:
    """The board's own integration of the motion (what the robot really did)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    linear_mps: float = 0.0
    angular_rps: float = 0.0


class SimulatedOpencr:
    """Board state and the thread serving it on a pty. Thread-safe accessors for tests."""

    def __init__(self, path: str, model_number: int = MODEL_NUMBER, battery_v: float = 12.0,
                 lose_velocity_writes: int = 0) -> None:
        self.path = path
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # bytes pass through unchanged: no echo, no CR/LF translation
        if os.path.lexists(path):
            os.unlink(path)
        os.symlink(os.ttyname(self._slave), path)
        self._table = bytearray(TABLE_BYTES)
        struct.pack_into("<H", self._table, ADDR_MODEL_NUMBER, model_number)
        self._table[ADDR_FIRMWARE_VERSION] = FIRMWARE_VERSION
        self._table[ADDR_ID] = DEVICE_ID
        self._table[ADDR_DEVICE_READY] = 1
        struct.pack_into("<i", self._table, ADDR_BATTERY_VOLTAGE, round(battery_v * 100))
        struct.pack_into("<i", self._table, ADDR_BATTERY_PERCENTAGE, 10000)
        struct.pack_into("<4f", self._table, ADDR_IMU_ORIENTATION_W, 1.0, 0.0, 0.0, 0.0)
        self.truth = GroundTruth()
        self._wheel_rad = [0.0, 0.0]  # left, right wheel angle
        self._lock = threading.Lock()
        self._parser = dxl.PacketParser()
        self._corrupt_replies = 0
        self._lost_velocity_writes = lose_velocity_writes  # velocity writes to lose on the wire (not applied, not answered)
        self._silent = False  # answers nothing (a hung board, a USB hub that stopped passing data)
        self._heartbeat_seen = (self._table[ADDR_HEARTBEAT], time.monotonic())
        self.heartbeat_writes = 0
        self.heartbeat_stops = 0  # times the board zeroed motion because the heartbeat went stale
        self.last_heartbeat_stop_delay_s: float | None = None  # last beat → that zeroing (board clock)
        self.cmd_writes: list[tuple[float, tuple[int, ...]]] = []  # (time, six i32) per write at 150
        self.cmd_write_lengths: list[int] = []  # bytes of each write starting at 150 (24: the block alone)
        self._imu_yaw_offset_rad = 0.0  # an IMU that disagrees with the wheels (they slip, it does not)
        self._start = time.monotonic()
        self._last_step = self._start
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="sim-opencr", daemon=True)
        self._thread.start()

    # ---- test-facing accessors -------------------------------------------------------------
    @property
    def crc_errors(self) -> int:
        return self._parser.crc_errors

    def read_table(self, address: int, fmt: str) -> tuple:
        with self._lock:
            return struct.unpack_from(fmt, self._table, address)

    def ground_truth(self) -> GroundTruth:
        with self._lock:
            return dataclasses.replace(self.truth)

    def corrupt_next_replies(self, count: int = 1) -> None:
        """Send the next `count` status packets with a broken CRC."""
        with self._lock:
            self._corrupt_replies += count

    def lose_next_velocity_writes(self, count: int = 1) -> None:
        """The next `count` velocity writes never arrive: not applied, not answered."""
        with self._lock:
            self._lost_velocity_writes += count

    def offset_imu_yaw(self, offset_rad: float) -> None:
        """Report the IMU heading `offset_rad` off the wheels' (as if the wheels had slipped)."""
        with self._lock:
            self._imu_yaw_offset_rad = offset_rad

    def go_silent(self, silent: bool = True) -> None:
        """Stop (or resume) answering anything; while silent nothing written is applied either."""
        with self._lock:
            self._silent = silent

    def unplug(self) -> None:
        """Vanish like a pulled USB cable: the device node goes away and its file descriptors die."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        if os.path.islink(self.path):
            os.unlink(self.path)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    close = unplug

    # ---- serving ------------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._master], [], [], 0.005)
            self._step_physics()
            if not readable:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            for packet in self._parser.feed(data):
                reply = self._handle(packet)
                if reply is not None:
                    with self._lock:
                        if self._corrupt_replies > 0:
                            self._corrupt_replies -= 1
                            reply = reply[:-1] + bytes([reply[-1] ^ 0xFF])
                    try:
                        os.write(self._master, reply)
                    except OSError:
                        return

    def _handle(self, packet: dxl.Packet) -> bytes | None:
        if packet.device_id not in (DEVICE_ID, dxl.BROADCAST_ID):
            return None
        with self._lock:
            if self._silent:
                return None
            if packet.instruction == dxl.PING:
                params = self._table[0:2] + self._table[ADDR_FIRMWARE_VERSION : ADDR_FIRMWARE_VERSION + 1]
                return dxl.encode_status(DEVICE_ID, 0, bytes(params))
            if packet.device_id == dxl.BROADCAST_ID:
                return None  # only PING answers a broadcast
            if packet.instruction == dxl.READ:
                if len(packet.params) != 4:
                    return dxl.encode_status(DEVICE_ID, 0x05)
                address, length = struct.unpack("<HH", packet.params)
                if address + length > TABLE_BYTES:
                    return dxl.encode_status(DEVICE_ID, 0x07)
                return dxl.encode_status(DEVICE_ID, 0, bytes(self._table[address : address + length]))
            if packet.instruction == dxl.WRITE:
                if len(packet.params) < 3:
                    return dxl.encode_status(DEVICE_ID, 0x05)
                (address,) = struct.unpack_from("<H", packet.params)
                data = packet.params[2:]
                end = address + len(data)
                if not all(any(lo <= a < hi for lo, hi in WRITABLE) for a in range(address, end)):
                    return dxl.encode_status(DEVICE_ID, 0x07)
                if address == ADDR_CMD_VELOCITY and self._lost_velocity_writes > 0:
                    self._lost_velocity_writes -= 1
                    return None
                self._table[address:end] = data
                if address == ADDR_CMD_VELOCITY:
                    self.cmd_write_lengths.append(len(data))
                if address <= ADDR_HEARTBEAT < end:
                    self.heartbeat_writes += 1
                if address <= ADDR_CMD_VELOCITY and end >= ADDR_CMD_VELOCITY + 24:
                    self.cmd_writes.append((time.time(), struct.unpack_from("<6i", self._table, ADDR_CMD_VELOCITY)))
                return dxl.encode_status(DEVICE_ID, 0)
            return dxl.encode_status(DEVICE_ID, 0x02)  # the board knows no other instruction

    def _step_physics(self) -> None:
        now = time.monotonic()
        with self._lock:
            dt = now - self._last_step
            self._last_step = now
            struct.pack_into("<I", self._table, ADDR_MILLIS, int((now - self._start) * 1000) & 0xFFFFFFFF)
            beat = self._table[ADDR_HEARTBEAT]
            if beat != self._heartbeat_seen[0]:
                self._heartbeat_seen = (beat, now)
            elif now - self._heartbeat_seen[1] > HEARTBEAT_TIMEOUT_S:
                if any(self._table[ADDR_CMD_VELOCITY : ADDR_CMD_VELOCITY + 24]):
                    self.heartbeat_stops += 1
                    self.last_heartbeat_stop_delay_s = now - self._heartbeat_seen[1]
                self._table[ADDR_CMD_VELOCITY : ADDR_CMD_VELOCITY + 24] = bytes(24)
            cmd = struct.unpack_from("<6i", self._table, ADDR_CMD_VELOCITY)
            torque = self._table[ADDR_TORQUE_ENABLE] == 1
            v = min(max(cmd[0] / 100.0, -MAX_LINEAR_MPS), MAX_LINEAR_MPS) if torque else 0.0
            w = min(max(cmd[5] / 100.0, -MAX_ANGULAR_RPS), MAX_ANGULAR_RPS) if torque else 0.0
            t = self.truth
            # Exact arc integration over dt (the velocity is constant within one step).
            if abs(w) > 1e-12:
                t.x_m += v / w * (math.sin(t.yaw_rad + w * dt) - math.sin(t.yaw_rad))
                t.y_m -= v / w * (math.cos(t.yaw_rad + w * dt) - math.cos(t.yaw_rad))
            else:
                t.x_m += v * dt * math.cos(t.yaw_rad)
                t.y_m += v * dt * math.sin(t.yaw_rad)
            t.yaw_rad = math.remainder(t.yaw_rad + w * dt, 2 * math.pi)
            t.linear_mps, t.angular_rps = v, w
            wheel_rps = ((v - w * WHEEL_SEPARATION_M / 2) / WHEEL_RADIUS_M, (v + w * WHEEL_SEPARATION_M / 2) / WHEEL_RADIUS_M)
            for i in (0, 1):
                self._wheel_rad[i] += wheel_rps[i] * dt
            ticks = [round(a * TICKS_PER_REV / (2 * math.pi)) for a in self._wheel_rad]
            wrapped = [((tk + 2**31) % 2**32) - 2**31 for tk in ticks]
            rpm_units = [round(r * 60 / (2 * math.pi) / RPM_PER_UNIT) for r in wheel_rps]
            struct.pack_into("<2i", self._table, ADDR_PRESENT_VELOCITY_LEFT, *rpm_units)
            struct.pack_into("<2i", self._table, ADDR_PRESENT_POSITION_LEFT, *wrapped)
            struct.pack_into("<f", self._table, ADDR_IMU_ANGULAR_VELOCITY_Z, w)
            half = (t.yaw_rad + self._imu_yaw_offset_rad) / 2
            struct.pack_into("<4f", self._table, ADDR_IMU_ORIENTATION_W, math.cos(half), 0.0, 0.0, math.sin(half))


def main() -> None:
    parser = argparse.ArgumentParser(description="Simulated TurtleBot3 OpenCR board on a pty.")
    parser.add_argument("--path", required=True, help="symlink path at which the serial device appears")
    parser.add_argument("--model-number", type=lambda s: int(s, 0), default=MODEL_NUMBER)
    args = parser.parse_args()
    board = SimulatedOpencr(args.path, model_number=args.model_number)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # so `kill` also removes the device symlink
    print(f"simulated OpenCR at {args.path}", flush=True)
    try:
        while True:
            time.sleep(1.0)
            t = board.ground_truth()
            print(f"x={t.x_m:.3f} y={t.y_m:.3f} yaw={t.yaw_rad:.3f} v={t.linear_mps:.2f} w={t.angular_rps:.2f}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        board.unplug()


if __name__ == "__main__":
    main()
