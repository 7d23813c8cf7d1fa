"""How the simulator's camera frames reach the server: through the encoders a robot's publisher uses.

A *carrier* takes a rendered `RgbdFrame` (float32 metres) and returns it as the server would have
it after the wire — encoded as the robot sends it, then decoded as the rosbridge link decodes it —
with the bytes it took on the wire and the server's decode time, for the uplink telemetry:

- `raw`: the frame as rendered (a raw `sensor_msgs/Image` 32FC1 + rgb8: 7.4 MB a frame at HD720);
- `png`, `rvl`: depth as a 16UC1 (millimetre) image through `compressedDepth` (rf.links.
  compressed_depth: lossless on the millimetres, as a RealSense, an OAK-D or the ZED's
  `openni_depth_mode` publishes), colour raw;
- `stereo`: the depth the operator's side matched from the JPEG pair (`rf.links.stereo_stream`), as it
  is: the pair's own bytes are what crossed the wire.

Adding a transport is a carrier factory here plus its name in `SimTransport` (rf.sim.config).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Literal

import numpy as np

from rf.links import compressed_depth
from rf.links.base import RgbdFrame

SimTransport = Literal["raw", "png", "rvl", "stereo"]


@dataclasses.dataclass(frozen=True)
class Carried:
    frame: RgbdFrame  # as the server decodes it
    wire_bytes: int  # the frame's message payloads (depth + colour)
    decode_s: float  # server CPU to decode it


Carrier = Callable[[RgbdFrame], Carried]


def _color_bytes(frame: RgbdFrame) -> int:
    return frame.color.nbytes if frame.color is not None else 0


def _raw() -> Carrier:
    def carry(frame: RgbdFrame) -> Carried:
        return Carried(frame, frame.depth.nbytes + _color_bytes(frame), 0.0)
    return carry


def millimetres(depth: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """(H, W) depth in any unit → uint16 millimetres (0 = no reading, as are NaN/inf and < 0.5 mm)."""
    metres = depth.astype(np.float32) * np.float32(depth_scale_m)
    mm = np.where(np.isfinite(metres), np.rint(metres * 1000.0), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def _compressed_depth(codec: compressed_depth.Codec) -> Carrier:
    def carry(frame: RgbdFrame) -> Carried:
        format_field, data = compressed_depth.encode(millimetres(frame.depth, frame.depth_scale_m), codec)
        started_s = time.perf_counter()
        depth, scale = compressed_depth.decode(format_field, data)
        decode_s = time.perf_counter() - started_s
        return Carried(dataclasses.replace(frame, depth=depth, depth_scale_m=scale), len(data) + _color_bytes(frame), decode_s)
    return carry


CARRIERS: dict[str, Callable[[], Carrier]] = {
    "raw": _raw,
    "png": lambda: _compressed_depth("png"),
    "rvl": lambda: _compressed_depth("rvl"),
    "stereo": _raw,  # matched before it reaches the carrier; metered as its depth (see `label`)
}


def make_carrier(transport: str) -> Carrier:
    if transport not in CARRIERS:
        raise ValueError(f"unknown sim transport {transport!r} (know {sorted(CARRIERS)})")
    return CARRIERS[transport]()


def label(transport: str) -> str:
    """The transport as the uplink telemetry names it (the rosbridge link's wording)."""
    if transport == "stereo":
        return "stereo pair (JPEG), matched here"
    return "raw 32FC1 + rgb8 colour" if transport == "raw" else f"compressedDepth {transport} (16UC1) + rgb8 colour"
