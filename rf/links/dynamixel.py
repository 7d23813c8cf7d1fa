"""DYNAMIXEL Protocol 2.0 packets: framing, CRC-16 and byte stuffing.

Shared by the OpenCR link (`rf.links.opencr`) and the simulated board in the tests, so both ends
speak exactly the same bytes. Layout of every packet (ROBOTIS e-Manual, "Protocol 2.0"):

    FF FF FD 00 | id | length (u16 LE) | instruction | params ... | crc16 (u16 LE)

- `length` counts instruction + params + the two CRC bytes, *after* stuffing.
- Byte stuffing: inside instruction + params, every `FF FF FD` is sent as `FF FF FD FD`, so the
  header never appears in a body. The CRC is taken over the stuffed packet (header to last param),
  as ROBOTIS's DynamixelSDK `Protocol2PacketHandler` does.
- CRC: CRC-16 with polynomial 0x8005, initial value 0, no reflection, no final xor
  (CRC-16/BUYPASS; check value 0xFEE8 for b"123456789").
- Status packets (replies) carry instruction 0x55 and an error byte as their first parameter.

We keep our own small layer rather than `dynamixel-sdk`: the SDK owns the port (its PortHandler
opens and configures the device itself, with its own timing based on the baud rate), has no
server side for the simulated board, and reports errors as integer codes. Here one parser serves
both ends, and errors are exceptions naming what was wrong.
"""

from __future__ import annotations

import dataclasses
import logging
import struct

log = logging.getLogger(__name__)

HEADER = b"\xff\xff\xfd\x00"
PING = 0x01
READ = 0x02
WRITE = 0x03
STATUS = 0x55
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

# Status error byte (bit 7 = hardware alert; low 7 bits = error number).
ERROR_NAMES = {
    0x01: "result fail",
    0x02: "instruction error",
    0x03: "CRC error",
    0x04: "data range error",
    0x05: "data length error",
    0x06: "data limit error",
    0x07: "access error",
}

# A body longer than this is garbage, not a packet (the biggest OpenCR read is ~200 bytes).
MAX_BODY_BYTES = 4096


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/0x8005 (init 0, MSB first) of `data`, continuing from `crc`."""
    for byte in bytes(data):
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert an extra 0xFD after every `FF FF FD` in an (instruction + params) body."""
    return body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(body: bytes) -> bytes:
    """Undo `stuff`."""
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


class DynamixelError(RuntimeError):
    """A packet that cannot be built, or a device that replied with an error."""


@dataclasses.dataclass(frozen=True)
class Packet:
    """One decoded packet. For status packets, `error` is the error byte and `params` follow it."""

    device_id: int
    instruction: int
    params: bytes
    error: int = 0

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS

    def error_text(self) -> str:
        """Human-readable error byte of a status packet ("" when there is none)."""
        if not self.error:
            return ""
        text = ERROR_NAMES.get(self.error & 0x7F, f"error 0x{self.error & 0x7F:02x}")
        return text + (" (hardware alert)" if self.error & 0x80 else "")


def encode(device_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete packet on the wire (stuffed, with CRC)."""
    if not 0 <= device_id <= 0xFE or device_id == 0xFD:
        raise DynamixelError(f"device id must be 0..252 or 254 (broadcast), not {device_id}")
    if not 0 <= instruction <= 0xFF:
        raise DynamixelError(f"instruction must be a byte, not {instruction}")
    body = stuff(bytes([instruction]) + bytes(params))
    if len(body) > MAX_BODY_BYTES:
        raise DynamixelError(f"packet body of {len(body)} bytes exceeds {MAX_BODY_BYTES}")
    head = HEADER + bytes([device_id]) + struct.pack("<H", len(body) + 2)
    packet = head + body
    return packet + struct.pack("<H", crc16(packet))


def encode_ping(device_id: int) -> bytes:
    return encode(device_id, PING)


def encode_read(device_id: int, address: int, length: int) -> bytes:
    if not (0 <= address <= 0xFFFF and 1 <= length <= 0xFFFF):
        raise DynamixelError(f"read of {length} bytes at address {address} is out of range")
    return encode(device_id, READ, struct.pack("<HH", address, length))


def encode_write(device_id: int, address: int, data: bytes) -> bytes:
    if not (0 <= address <= 0xFFFF and data):
        raise DynamixelError(f"write of {len(data)} bytes at address {address} is out of range")
    return encode(device_id, WRITE, struct.pack("<H", address) + bytes(data))


def encode_status(device_id: int, error: int, params: bytes = b"") -> bytes:
    return encode(device_id, STATUS, bytes([error & 0xFF]) + bytes(params))


class PacketParser:
    """Incremental decoder of a byte stream into packets; resynchronises on garbage.

    Corrupted packets (bad CRC, impossible length) are dropped, counted in `crc_errors` /
    `framing_errors`, and parsing resumes at the next header.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.crc_errors = 0
        self.framing_errors = 0

    def clear(self) -> None:
        self._buffer.clear()

    def feed(self, data: bytes) -> list[Packet]:
        """Append received bytes; return every complete, valid packet found so far."""
        self._buffer += data
        packets: list[Packet] = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:
                # Keep a possible partial header at the tail; drop everything before it.
                keep = next((k for k in (3, 2, 1) if self._buffer.endswith(HEADER[:k])), 0)
                del self._buffer[: len(self._buffer) - keep]
                return packets
            del self._buffer[:start]
            if len(self._buffer) < 7:
                return packets
            device_id = self._buffer[4]
            (length,) = struct.unpack_from("<H", self._buffer, 5)
            if length < 3 or length > MAX_BODY_BYTES + 2:
                self.framing_errors += 1
                log.warning("dropped a DYNAMIXEL packet with impossible length %d", length)
                del self._buffer[:1]
                continue
            total = 7 + length
            if len(self._buffer) < total:
                return packets
            raw = bytes(self._buffer[:total])
            (crc_rx,) = struct.unpack_from("<H", raw, total - 2)
            if crc16(raw[:-2]) != crc_rx:
                self.crc_errors += 1
                log.warning("dropped a DYNAMIXEL packet with a bad CRC (id %d, %d bytes)", device_id, total)
                del self._buffer[:1]  # the real header may sit inside the corrupted bytes
                continue
            del self._buffer[:total]
            body = unstuff(raw[7:-2])
            instruction = body[0]
            if instruction == STATUS:
                if len(body) < 2:
                    self.framing_errors += 1
                    log.warning("dropped a DYNAMIXEL status packet without an error byte")
                    continue
                packets.append(Packet(device_id, STATUS, body[2:], body[1]))
            else:
                packets.append(Packet(device_id, instruction, body[1:]))
