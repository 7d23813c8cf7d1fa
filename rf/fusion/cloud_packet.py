"""The live cloud as one compact binary message for the WebXR page's websocket.

Layout (little-endian), 40-byte header then two arrays:

    0  4s   magic b"RFLC"
    4  u16  version (1)
    6  u16  flags (0)
    8  u32  count N
    12 u32  seq (the server's cloud counter: a gap means frames were skipped, latest wins)
    16 f64  stamp_s (capture time of the newest frame, `time.time()` seconds)
    24 3f32 origin_world_m (centre of the points' bounding box)
    36 f32  step_m (quantisation step)
    40      positions (N, 3) int16: p_world = origin + step · q
    40+6N   colours (N, 3) uint8 RGB

Positions are quantised relative to the frame's own origin: a depth camera's frame spans a few
metres, so 16 bits give sub-millimetre steps where float16 world coordinates (viser's) lose
millimetres a few metres from the world origin. Nine bytes a point, as viser's float16 + u8.
"""

from __future__ import annotations

import struct

import numpy as np

from rf.jit import jit

MAGIC = b"RFLC"
VERSION = 1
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


def encode_cloud(points_world: np.ndarray, colors: np.ndarray, stamp_s: float, seq: int) -> bytes:
    """points_world (N, 3) float32 metres, colors (N, 3) uint8 → one message."""
    n = len(points_world)
    if n:
        origin, q, step = _quantise(np.ascontiguousarray(points_world, np.float32))
    else:
        origin, q, step = np.zeros(3, np.float32), np.zeros((0, 3), np.int16), MIN_STEP_M
    header = HEADER.pack(MAGIC, VERSION, 0, n, seq & 0xFFFFFFFF, stamp_s, *origin.tolist(), step)
    return header + q.astype("<i2", copy=False).tobytes() + np.ascontiguousarray(colors, np.uint8).tobytes()


def decode_cloud(message: bytes) -> tuple[np.ndarray, np.ndarray, float, int]:
    """(points_world (N, 3) float32, colors (N, 3) uint8, stamp_s, seq); ValueError if malformed."""
    if len(message) < HEADER.size:
        raise ValueError(f"a cloud message of {len(message)} bytes is shorter than its {HEADER.size}-byte header")
    magic, version, _, n, seq, stamp_s, ox, oy, oz, step = HEADER.unpack_from(message)
    if magic != MAGIC or version != VERSION:
        raise ValueError(f"not a version-{VERSION} cloud message (magic {magic!r}, version {version})")
    if len(message) != HEADER.size + 9 * n:
        raise ValueError(f"a cloud message of {n} points needs {HEADER.size + 9 * n} bytes, got {len(message)}")
    q = np.frombuffer(message, "<i2", 3 * n, HEADER.size).reshape(n, 3)
    colors = np.frombuffer(message, np.uint8, 3 * n, HEADER.size + 6 * n).reshape(n, 3)
    points = (q.astype(np.float32) * np.float32(step) + np.array([ox, oy, oz], np.float32)).astype(np.float32)
    return points, colors, stamp_s, seq
