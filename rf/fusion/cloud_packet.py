"""The live cloud as one compact binary message for the WebXR page's websocket.

Layout (little-endian), 40-byte header then two arrays:

    0  4s   magic b"RFLC"
    4  u16  version (2)
    6  u16  flags: bit 0 DEFLATED, the arrays after the header are one raw deflate stream
    8  u32  count N
    12 u32  seq (the server's cloud counter: a gap means frames were skipped, latest wins)
    16 f64  stamp_s (capture time of the newest frame, `time.time()` seconds)
    24 3f32 origin_world_m (centre of the points' bounding box)
    36 f32  step_m (quantisation step)
    40      positions (3, N) int16, one plane per axis, each delta-coded (wrapping):
            q[i] = Σ d[0..i], p_world = origin + step · q
    40+6N   colours (N,) uint16 RGB565

Positions are quantised relative to the frame's own origin: a depth camera's frame spans a few
metres, so 16 bits give sub-millimetre steps where float16 world coordinates (viser's) lose
millimetres a few metres from the world origin. Eight bytes a point (version 1: nine, with u8
RGB). The planes and deltas are for deflate: the fusion's points come in image-row order, so
neighbours differ by a few steps. The XR route deflates a remote page's messages (`deflate_level`,
in its worker thread: zlib releases the GIL) and the page inflates them with the browser's
DecompressionStream; the server declines the websocket's own permessage-deflate, which would run
on its event loop (`server.app.uvicorn_config`). A real Redwood frame deflates at level 1 to 3.9 B
a point (version 1 through the socket's deflate: 5.5; bench/bench_xr.py). Sorting the points first
would save another 4 % for a millisecond a frame; not done.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from rf.jit import jit

MAGIC = b"RFLC"
VERSION = 2
BYTES_PER_POINT = 8  # before deflate
DEFLATED = 1  # flags bit
MAX_POINTS = 1 << 22  # refused above this when inflating (a deflate bomb would claim more)
HEADER = struct.Struct("<4sHHIId3ff")
MIN_STEP_M = 1e-5


def select_points(age_frames: np.ndarray, budget: int) -> np.ndarray | None:
    """Indices of at most `budget` points, newest frame first, each group thinned evenly; None
    when all fit. The newest frame is kept whole when it fits, the trail fills what is left."""
    n = len(age_frames)
    if n <= budget:
        return None
    newest = np.flatnonzero(age_frames == 0)
    older = np.flatnonzero(age_frames != 0)
    if len(newest) >= budget:
        return newest[_even(len(newest), budget)]
    return np.concatenate([newest, older[_even(len(older), budget - len(newest))]])


def _even(n: int, k: int) -> np.ndarray:
    """k indices spread evenly over range(n) (a stride over the image rows keeps the frame whole)."""
    return (np.arange(k, dtype=np.int64) * n) // max(k, 1)


@jit
def _quantise(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(N, 3) float32 → (origin (3,) float32, q (N, 3) int16, step): two passes, no temporaries
    (numpy's axis-0 reductions and arithmetic over (N, 3) cost several times more here)."""
    n = points.shape[0]
    lo = np.empty(3, np.float32)
    hi = np.empty(3, np.float32)
    for k in range(3):
        lo[k] = points[0, k]
        hi[k] = points[0, k]
    for i in range(1, n):
        for k in range(3):
            v = points[i, k]
            if v < lo[k]:
                lo[k] = v
            elif v > hi[k]:
                hi[k] = v
    origin = np.empty(3, np.float32)
    extent = 0.0
    for k in range(3):
        origin[k] = np.float32(0.5 * (lo[k] + hi[k]))
        extent = max(extent, float(hi[k] - lo[k]))
    step = max(extent / 65534.0, MIN_STEP_M)
    inv = 1.0 / step
    q = np.empty((n, 3), np.int16)
    for i in range(n):
        for k in range(3):
            q[i, k] = np.int16(round((points[i, k] - origin[k]) * inv))
    return origin, q, step


def encode_cloud(points_world: np.ndarray, colors: np.ndarray, stamp_s: float, seq: int,
                 deflate_level: int | None = None) -> bytes:
    """points_world (N, 3) float32 metres, colors (N, 3) uint8 → one message; with a zlib
    `deflate_level` (1 fastest .. 9), its arrays deflated."""
    n = len(points_world)
    if n:
        origin, q, step = _quantise(np.ascontiguousarray(points_world, np.float32))
    else:
        origin, q, step = np.zeros(3, np.float32), np.zeros((0, 3), np.int16), MIN_STEP_M
    deltas = np.diff(q.T, axis=1, prepend=np.zeros((3, 1), np.int16))  # (3, N); int16 arithmetic wraps
    body = deltas.astype("<i2", copy=False).tobytes() + _to_rgb565(colors).astype("<u2").tobytes()
    flags = 0
    if deflate_level is not None:
        compressor = zlib.compressobj(deflate_level, zlib.DEFLATED, -15)  # raw: DecompressionStream("deflate-raw")
        body, flags = compressor.compress(body) + compressor.flush(), DEFLATED
    return HEADER.pack(MAGIC, VERSION, flags, n, seq & 0xFFFFFFFF, stamp_s, *origin.tolist(), step) + body


def decode_cloud(message: bytes) -> tuple[np.ndarray, np.ndarray, float, int]:
    """(points_world (N, 3) float32, colors (N, 3) uint8, stamp_s, seq); ValueError if malformed."""
    if len(message) < HEADER.size:
        raise ValueError(f"a cloud message of {len(message)} bytes is shorter than its {HEADER.size}-byte header")
    magic, version, flags, n, seq, stamp_s, ox, oy, oz, step = HEADER.unpack_from(message)
    if magic != MAGIC or version != VERSION:
        raise ValueError(f"not a version-{VERSION} cloud message (magic {magic!r}, version {version})")
    body = memoryview(message)[HEADER.size:]
    if flags & DEFLATED:
        if n > MAX_POINTS:
            raise ValueError(f"a cloud message claims {n} points, more than {MAX_POINTS}")
        inflater = zlib.decompressobj(-15)
        try:
            body = inflater.decompress(body, BYTES_PER_POINT * n + 1)
        except zlib.error as exc:
            raise ValueError(f"a deflated cloud message does not inflate: {exc}") from None
    if len(body) != BYTES_PER_POINT * n:
        raise ValueError(f"a cloud message of {n} points needs {BYTES_PER_POINT * n} bytes of arrays, got {len(body)}")
    deltas = np.frombuffer(body, "<i2", 3 * n).reshape(3, n)
    q = np.cumsum(deltas, axis=1, dtype=np.int64).astype(np.int16).T  # (N, 3): wrapping, as encoded
    rgb565 = np.frombuffer(body, "<u2", n, 6 * n)
    points = (q.astype(np.float32) * np.float32(step) + np.array([ox, oy, oz], np.float32)).astype(np.float32)
    return points, _from_rgb565(rgb565), stamp_s, seq


def _to_rgb565(colors: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB → (N,) uint16: 5 bits red, 6 green, 5 blue, each rounded (back from
    `_from_rgb565` within 4 of 255 in red and blue, 2 in green; truncating would be 7 and 3)."""
    c = colors.astype(np.uint32)
    r, g, b = ((c[:, 0] * 31 + 127) // 255, (c[:, 1] * 63 + 127) // 255, (c[:, 2] * 31 + 127) // 255)
    return ((r << 11) | (g << 5) | b).astype(np.uint16)


def _from_rgb565(v: np.ndarray) -> np.ndarray:
    """(N,) uint16 → (N, 3) uint8 RGB, each channel's top bits repeated into its low ones."""
    r, g, b = (v >> 11) & 31, (v >> 5) & 63, v & 31
    return np.stack([(r << 3) | (r >> 2), (g << 2) | (g >> 4), (b << 3) | (b >> 2)], axis=1).astype(np.uint8)
