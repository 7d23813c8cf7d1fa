"""DYNAMIXEL Protocol 2.0 packet layer: CRC, stuffing, framing, resynchronisation."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rf.links import dynamixel as dxl


def test_crc_check_value_of_crc16_buypass() -> None:
    # CRC-16/BUYPASS (poly 0x8005, init 0, no reflection): the catalogue check value.
    assert dxl.crc16(b"123456789") == 0xFEE8


def test_ping_packet_matches_the_emanual_example() -> None:
    # ROBOTIS e-Manual, Protocol 2.0 PING example for ID 1: FF FF FD 00 01 03 00 01 19 4E.
    assert dxl.encode_ping(1) == bytes.fromhex("FFFFFD0001030001194E")


def test_read_packet_matches_the_emanual_example() -> None:
    # e-Manual READ example: ID 1, address 132, 4 bytes → ... 02 84 00 04 00 1D 15.
    assert dxl.encode_read(1, 132, 4) == bytes.fromhex("FFFFFD0001070002840004001D15")


def test_stuffing_inserts_fd_and_length_counts_stuffed_bytes() -> None:
    packet = dxl.encode_write(200, 150, b"\xff\xff\xfd\x01")
    (length,) = struct.unpack_from("<H", packet, 5)
    body = packet[7:-2]
    assert b"\xff\xff\xfd\xfd" in body
    assert length == len(body) + 2 == 1 + 2 + 5 + 2  # instruction, address, stuffed data, crc
    [decoded] = dxl.PacketParser().feed(packet)
    assert decoded.params == struct.pack("<H", 150) + b"\xff\xff\xfd\x01"


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 252), st.binary(max_size=300), st.integers(0, 7), st.binary(max_size=20))
def test_roundtrip_any_payload_split_anywhere(device_id: int, params: bytes, split: int, noise: bytes) -> None:
    packet = dxl.encode_status(device_id, 0, params)
    stream = noise.replace(b"\xff", b"") + packet
    parser = dxl.PacketParser()
    cut = min(split * 7, len(stream))
    got = parser.feed(stream[:cut]) + parser.feed(stream[cut:])
    assert got == [dxl.Packet(device_id, dxl.STATUS, params, 0)]


def test_bad_crc_is_dropped_and_the_next_packet_still_parses() -> None:
    good = dxl.encode_status(200, 0, b"\x00\x50\x02")
    bad = bytearray(good)
    bad[-1] ^= 0x01
    parser = dxl.PacketParser()
    packets = parser.feed(bytes(bad) + good)
    assert packets == [dxl.Packet(200, dxl.STATUS, b"\x00\x50\x02", 0)]
    assert parser.crc_errors == 1


def test_impossible_length_is_skipped() -> None:
    junk = dxl.HEADER + bytes([1]) + struct.pack("<H", 60000)
    good = dxl.encode_ping(1)
    parser = dxl.PacketParser()
    assert parser.feed(junk + good) == [dxl.Packet(1, dxl.PING, b"")]
    assert parser.framing_errors == 1


def test_status_error_text() -> None:
    [packet] = dxl.PacketParser().feed(dxl.encode_status(200, 0x87))
    assert packet.error_text() == "access error (hardware alert)"


def test_bad_arguments_raise_one_error_type() -> None:
    with pytest.raises(dxl.DynamixelError, match="device id"):
        dxl.encode(300, dxl.PING)
    with pytest.raises(dxl.DynamixelError, match="out of range"):
        dxl.encode_read(1, 10, 0)
