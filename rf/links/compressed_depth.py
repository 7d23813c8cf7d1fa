"""`compressedDepth`: image_transport's depth codec (`compressed_depth_image_transport`), both ways.

A `sensor_msgs/CompressedImage` on `<depth topic>/compressedDepth` carries
- `format`: `"<encoding>; compressedDepth <codec>"`, e.g. `16UC1; compressedDepth png` or
  `32FC1; compressedDepth rvl` (RVL since ROS 2 Jazzy). Older publishers write no codec
  (`16UC1; compressedDepth`) or only the encoding: both mean PNG.
- `data`: a 12-byte little-endian config header — int32 format (0, "inverse depth"), float32
  depthParam[2] — then a 16-bit PNG file, or for RVL uint32 cols, uint32 rows and the RVL stream
  (`rf.links.rvl`).
- 16UC1 (millimetres) is stored as it is (the publisher zeroes pixels beyond its depth_max first).
  32FC1 (metres) is stored quantised as inverse depth: `q = A / z + B` (uint16, 0 = no reading),
  read back as `z = A / (q − B)`, where the publisher sets `A = Q (Q + 1)` and `B = 1 − A / z_max`
  from its `depth_quantization` Q (default 100) and `depth_max` (default 10 m) and sends A and B
  in depthParam. The step is `z² / A`: about 0.4 mm at 2 m with the defaults.

`decode` is what the server needs (a clear `CompressedDepthError` for an unknown format or a corrupt
payload); `encode` is what the robot's publisher does (the simulator and the tests use it).
"""

from __future__ import annotations

import dataclasses
import struct
from typing import Literal

import cv2
import numpy as np

from rf.links import rvl
from rf.links.ros_messages import RosMessageError

Codec = Literal["png", "rvl"]
HEADER = struct.Struct("<iff")  # compressionFormat format; float depthParam[2]
INV_DEPTH = 0  # compressionFormat: the only one publishers write
DEFAULT_DEPTH_MAX_M = 10.0  # the publisher's parameter defaults
DEFAULT_DEPTH_QUANTIZATION = 100.0
_DEPTH_ENCODINGS = ("16UC1", "32FC1")
MAX_PIXELS = 4096 * 4096  # more than any depth camera sends


class CompressedDepthError(RosMessageError):
    """A compressedDepth message this codec cannot read: unknown format, or a corrupt payload."""


@dataclasses.dataclass(frozen=True)
class DepthFormat:
    encoding: str  # "16UC1" | "32FC1"
    codec: Codec

    def __str__(self) -> str:
        return f"{self.encoding}; compressedDepth {self.codec}"


def parse_format(format_field: str) -> DepthFormat:
    """The `format` of a compressedDepth message, as compressed_depth_image_transport reads it."""
    encoding, _, rest = (part.strip() for part in format_field.partition(";"))
    if encoding not in _DEPTH_ENCODINGS:
        raise CompressedDepthError(f"compressedDepth format {format_field!r}: depth encoding must be 16UC1 or 32FC1")
    words = rest.split()
    if not words or words == ["compressedDepth"]:
        return DepthFormat(encoding, "png")  # older publishers: no codec named means PNG
    if len(words) == 2 and words[0] == "compressedDepth" and words[1] in ("png", "rvl"):
        return DepthFormat(encoding, words[1])  # type: ignore[arg-type]
    raise CompressedDepthError(f"compressedDepth format {format_field!r} not supported (know png and rvl)")


def decode(format_field: str, data: bytes | memoryview) -> tuple[np.ndarray, float]:
    """(depth (H, W) uint16 or float32, metres per unit) from a compressedDepth message's fields.

    16UC1 comes back as uint16 millimetres (scale 0.001); 32FC1 as float32 metres (scale 1.0, NaN
    where the publisher had no reading).
    """
    fmt = parse_format(format_field)
    data = memoryview(data).cast("B")
    if len(data) <= HEADER.size:
        raise CompressedDepthError(f"compressedDepth ({fmt}) payload of {len(data)} bytes is shorter than its 12-byte header")
    _, quant_a, quant_b = HEADER.unpack_from(data)
    body = data[HEADER.size:]
    if fmt.codec == "png":
        pixels = cv2.imdecode(np.frombuffer(body, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if pixels is None or pixels.dtype != np.uint16 or pixels.ndim != 2:
            what = "not a PNG" if pixels is None else f"a {pixels.dtype} PNG of shape {pixels.shape}"
            raise CompressedDepthError(f"compressedDepth ({fmt}) payload is {what}, not a 16-bit single-channel PNG")
    else:
        if len(body) < 8:
            raise CompressedDepthError(f"compressedDepth ({fmt}) payload has no RVL size header")
        cols, rows = struct.unpack_from("<II", body)
        stream = body[8:]
        if rows == 0 or cols == 0 or rows * cols > MAX_PIXELS:  # before allocating what a corrupt header claims
            raise CompressedDepthError(f"compressedDepth ({fmt}) claims {cols}x{rows} pixels (corrupt)")
        try:
            pixels = rvl.decode(stream, cols, rows)
        except rvl.RvlError as exc:
            raise CompressedDepthError(f"compressedDepth ({fmt}): {exc}") from exc
    if fmt.encoding == "16UC1":
        return pixels, 0.001
    if not (np.isfinite(quant_a) and np.isfinite(quant_b) and quant_a > 0):
        raise CompressedDepthError(f"compressedDepth ({fmt}) header has no inverse-depth quantisation (A={quant_a}, B={quant_b})")
    q = pixels.astype(np.float32)
    with np.errstate(divide="ignore"):
        depth = np.float32(quant_a) / (q - np.float32(quant_b))
    depth[pixels == 0] = np.nan
    return depth, 1.0


def encode(
    depth: np.ndarray,
    codec: Codec,
    depth_max_m: float = DEFAULT_DEPTH_MAX_M,
    depth_quantization: float = DEFAULT_DEPTH_QUANTIZATION,
    png_level: int = 1,
) -> tuple[str, bytes]:
    """(format, data) as compressed_depth_image_transport publishes a depth image.

    depth: (H, W) uint16 millimetres (16UC1) or float32 metres (32FC1; 0/NaN/inf = no reading).
    Readings beyond `depth_max_m` are dropped, as the publisher does. `png_level` 1 rather than
    the publisher's default 9: on a 640x360 Redwood frame level 9 is 26 % smaller but ~70x the CPU
    (level 6: 24 % smaller at ~4.5x).
    """
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), not {depth.shape}")
    if depth.dtype == np.uint16:
        encoding, quant_a, quant_b = "16UC1", 0.0, 0.0
        pixels = np.where(depth > np.uint16(min(65535, depth_max_m * 1000.0)), np.uint16(0), depth)
    elif depth.dtype == np.float32:
        encoding = "32FC1"
        quant_a = depth_quantization * (depth_quantization + 1.0)
        quant_b = 1.0 - quant_a / depth_max_m
        valid = np.isfinite(depth) & (depth > 0) & (depth < depth_max_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.float32(quant_a) / depth + np.float32(quant_b)
        # The publisher truncates to uint16; values past 65535 (closer than A / (65535 − B)) are
        # clamped here rather than wrapped.
        pixels = np.where(valid, np.clip(q, 1, 65535), 0).astype(np.uint16)
    else:
        raise ValueError(f"depth must be uint16 (16UC1) or float32 (32FC1), not {depth.dtype}")
    header = HEADER.pack(INV_DEPTH, quant_a, quant_b)
    if codec == "png":
        ok, png = cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, png_level])
        if not ok:
            raise ValueError("OpenCV could not encode the depth image as PNG")
        body = png.tobytes()
    elif codec == "rvl":
        h, w = pixels.shape
        body = struct.pack("<II", w, h) + rvl.encode(pixels)
    else:
        raise ValueError(f"unknown compressedDepth codec {codec!r} (png or rvl)")
    return str(DepthFormat(encoding, codec)), header + body
