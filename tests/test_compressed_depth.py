"""compressedDepth (rf.links.compressed_depth) and RVL (rf.links.rvl) on real depth: the Redwood and
TUM frames in ../shared/fixtures. Lossless round trips are exact; 32FC1's inverse-depth
quantisation stays within its step; the wire layout is pinned against hand-built bytes as
compressed_depth_image_transport writes them; corrupt payloads give one clear error."""

from __future__ import annotations

import pathlib
import struct

import cv2
import numpy as np
import pytest

from rf.links import compressed_depth as cd
from rf.links import rvl
from rf.links.ros_messages import RosMessageError


@pytest.fixture(scope="module")
def real_depths(fixtures_dir: pathlib.Path) -> list[np.ndarray]:
    """(H, W) uint16 depth images of real scenes (Redwood mm, TUM 1/5000 m)."""
    paths = [fixtures_dir / "rgbd" / "redwood" / "depth" / f"0000{i}.png" for i in (0, 1)]
    paths.append(fixtures_dir / "rgbd" / "tum" / "TUM_depth.png")
    depths = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths]
    assert all(d is not None and d.dtype == np.uint16 for d in depths)
    return depths


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_16uc1_round_trip_is_exact_on_real_depth(real_depths, codec: str) -> None:
    for depth in real_depths:
        format_field, data = cd.encode(depth, codec, depth_max_m=65.535)  # no depth_max cut
        assert format_field == f"16UC1; compressedDepth {codec}"
        decoded, scale = cd.decode(format_field, data)
        assert scale == 0.001 and decoded.dtype == np.uint16
        np.testing.assert_array_equal(decoded, depth)
        assert len(data) < depth.nbytes / 2.5  # it does compress real depth (Redwood: ~3.4x)


def test_16uc1_drops_readings_beyond_depth_max_as_the_publisher_does(real_depths) -> None:
    depth = real_depths[0]
    decoded, _ = cd.decode(*cd.encode(depth, "rvl", depth_max_m=2.0))
    np.testing.assert_array_equal(decoded, np.where(depth > 2000, 0, depth))
    assert (depth > 2000).any() and (decoded > 0).any()


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_32fc1_inverse_depth_stays_within_its_quantisation_step(real_depths, codec: str) -> None:
    metres = real_depths[0].astype(np.float32) / 1000.0
    metres[metres == 0] = np.nan
    format_field, data = cd.encode(metres, codec)
    assert format_field == f"32FC1; compressedDepth {codec}"
    _, a, b = struct.unpack_from("<iff", data)
    assert a == pytest.approx(100 * 101) and b == pytest.approx(1 - 100 * 101 / 10.0)  # the publisher's defaults
    decoded, scale = cd.decode(format_field, data)
    assert scale == 1.0 and decoded.dtype == np.float32
    valid = np.isfinite(metres)
    np.testing.assert_array_equal(np.isfinite(decoded), valid)  # no reading stays no reading (NaN)
    step_m = metres[valid] ** 2 / a  # dz = z² / A per quantisation level
    assert np.all(np.abs(decoded[valid] - metres[valid]) <= step_m * 1.01 + 1e-6)
    assert np.abs(decoded[valid] - metres[valid]).max() > 0  # it is lossy, and the bound is what holds


def test_rvl_bit_layout_matches_the_reference_codec() -> None:
    # Pixels 0 0 5 6: codes zeros=2, non-zeros=2, zigzag(5)=10, zigzag(6-5)=2. 10 is 0b1010: the
    # low three bits (2) with the continuation bit (0xA), then 1. Nibbles fill a 32-bit word from
    # the top: 2 2 A 1 2 and zero padding = 0x22A12000, written little-endian.
    expected = struct.pack("<I", 0x22A12000)
    pixels = np.array([0, 0, 5, 6], dtype=np.uint16)
    assert rvl.encode(pixels) == expected
    np.testing.assert_array_equal(rvl.decode(expected, 4, 1), pixels.reshape(1, 4))


def test_a_hand_built_32fc1_message_decodes_as_the_subscriber_does() -> None:
    """The 12-byte header (int32 format 0, float32 A, B) then a 16-bit PNG of q = A / z + B."""
    a, b = 10100.0, -1009.0
    q = np.array([[0, 4041, 9091]], dtype=np.uint16)  # no reading, ~2 m, ~1 m
    data = struct.pack("<iff", 0, a, b) + cv2.imencode(".png", q)[1].tobytes()
    depth, _ = cd.decode("32FC1; compressedDepth", data)  # no codec named: PNG
    assert np.isnan(depth[0, 0])
    np.testing.assert_allclose(depth[0, 1:], [a / (4041 - b), a / (9091 - b)], rtol=1e-6)
    assert depth[0, 1] == pytest.approx(2.0, abs=1e-3) and depth[0, 2] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("format_field, codec", [
    ("16UC1; compressedDepth png", "png"), ("16UC1; compressedDepth rvl", "rvl"), ("32FC1; compressedDepth rvl", "rvl"),
    ("16UC1; compressedDepth", "png"), ("16UC1", "png"),  # older publishers: PNG
])
def test_format_names_the_codec(format_field: str, codec: str) -> None:
    assert cd.parse_format(format_field).codec == codec


@pytest.mark.parametrize("format_field, says", [
    ("16UC1; compressedDepth zstd", "not supported"), ("rgb8; jpeg compressed bgr8", "16UC1 or 32FC1"),
    ("", "16UC1 or 32FC1"), ("16UC1; jpeg", "not supported"),
])
def test_an_unsupported_format_is_one_clear_error(format_field: str, says: str) -> None:
    with pytest.raises(cd.CompressedDepthError, match=says) as raised:
        cd.decode(format_field, b"\0" * 64)
    assert isinstance(raised.value, RosMessageError)  # the link logs and survives it as a bad message
    assert "\n" not in str(raised.value) and repr(format_field) in str(raised.value)


@pytest.mark.parametrize("codec", ["png", "rvl"])
def test_a_corrupt_payload_is_one_clear_error(real_depths, codec: str) -> None:
    format_field, data = cd.encode(real_depths[0], codec)
    cases = {
        "truncated": data[: len(data) // 2],
        "header only": data[:12],
        "garbage": data[:12] + bytes(range(256)) * 8,
    }
    if codec == "rvl":
        cases["absurd size"] = data[:12] + struct.pack("<II", 100_000, 100_000) + data[20:]
    for what, payload in cases.items():
        with pytest.raises(cd.CompressedDepthError) as raised:
            cd.decode(format_field, payload)
        message = str(raised.value)
        assert "\n" not in message and codec in message, (what, message)


def test_rvl_decode_never_writes_past_the_image() -> None:
    # A stream whose zeros run claims more pixels than the image has.
    stream = rvl.encode(np.zeros(1000, dtype=np.uint16))
    with pytest.raises(rvl.RvlError, match="runs past"):
        rvl.decode(stream, 10, 10)


def test_rvl_round_trip_on_adversarial_pixels() -> None:
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 65536, size=(97, 131)).astype(np.uint16)
    pixels[rng.random(pixels.shape) < 0.4] = 0  # isolated zeros and non-zeros, deltas of every size
    pixels[0, :3] = (65535, 1, 65535)  # the largest jumps both ways
    np.testing.assert_array_equal(rvl.decode(rvl.encode(pixels), 131, 97), pixels)
    blank = np.zeros((720, 1280), dtype=np.uint16)
    np.testing.assert_array_equal(rvl.decode(rvl.encode(blank), 1280, 720), blank)
