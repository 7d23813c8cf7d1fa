"""Write Niantic `.spz` version 3 (the gzip form Spark and Niantic's own library read).

The layout is `rf.scene.spz`'s (the reader): a 16-byte header, then per attribute every
Gaussian in turn: positions (3 × 24-bit fixed point with `fractional_bits`), alphas, colours,
scales, "smallest three" rotations, SH, all gzip-compressed as one stream. The scene's axes are
written as RUB (F = diag(1, −1, −1) applied, as the reader undoes), so a scene read back with
`read_spz` is the scene written, within the format's quantisation:

    position  2^-fractional_bits m (12 bits: 0.24 mm, ±2048 m)
    alpha     1/255 in opacity
    colour    1/(255·0.15) in f_dc
    log scale 1/16
    rotation  9 bits per component of the smallest three (about 0.0014)
    SH        degree 1 at 5 bits, degrees 2-3 at 4 bits (Niantic's default buckets, which make the
              gzip stream markedly smaller; each value still decodes as (u − 128)/128)
"""

from __future__ import annotations

import gzip
import struct

import numpy as np

from rf.jit import jit
from rf.scene.gaussians import GaussianScene
from rf.scene.spz import COLOR_SCALE, MAGIC, _sh_signs_rub_to_rdf

VERSION = 3
FRACTIONAL_BITS = 12
SH1_BITS = 5
SH_REST_BITS = 4


def encode_spz(scene: GaussianScene, fractional_bits: int = FRACTIONAL_BITS, compresslevel: int = 6) -> bytes:
    """The scene as `.spz` v3 bytes (gzip). ValueError when a position does not fit 24 bits."""
    n, k = scene.count, scene.sh_rest.shape[1]
    flip = np.array([1.0, -1.0, -1.0])
    means_rub = scene.means.astype(np.float64) * flip
    fixed = np.round(means_rub * (1 << fractional_bits)).astype(np.int64)  # (N, 3)
    limit = 1 << 23
    if n and (fixed.min() < -limit or fixed.max() >= limit):
        raise ValueError(f"a position beyond ±{limit / (1 << fractional_bits):.0f} m does not fit .spz's 24-bit "
                         f"fixed point at {fractional_bits} fractional bits")
    fixed &= 0xFFFFFF
    positions = np.stack([fixed & 0xFF, (fixed >> 8) & 0xFF, fixed >> 16], axis=-1).astype(np.uint8)  # (N, 3, 3)

    alphas = np.round(scene.opacities.astype(np.float64) * 255.0).clip(0, 255).astype(np.uint8)
    colours = _u8(255.0 * (0.5 + COLOR_SCALE * scene.sh_dc.astype(np.float64)))
    scales = _u8((scene.log_scales.astype(np.float64) + 10.0) * 16.0)
    rotations = _smallest_three(scene.unit_quats_wxyz)

    # RDF → RUB flips the same signs as the reader's RUB → RDF.
    sh_u8 = _sh_quantise(np.ascontiguousarray(scene.sh_rest), _sh_signs_rub_to_rdf(k))

    degree = scene.sh_degree
    header = struct.pack("<IIIBBBB", MAGIC, VERSION, n, degree, fractional_bits, 0, 0)
    body = b"".join(a.tobytes() for a in (positions, alphas, colours, scales, rotations, sh_u8))
    return gzip.compress(header + body, compresslevel=compresslevel, mtime=0)


def _u8(values: np.ndarray) -> np.ndarray:
    return np.round(values).clip(0, 255).astype(np.uint8)


@jit
def _sh_quantise(sh_rest: np.ndarray, signs: np.ndarray) -> np.ndarray:
    """(N, K, 3) float32 → u8 in (u − 128)/128 coding, degree 1 rounded to multiples of
    2^(8 − SH1_BITS), higher degrees to 2^(8 − SH_REST_BITS), as Niantic's writer does (one pass:
    numpy's strided slices of a (N, 15, 3) array cost several times more)."""
    n, k, _ = sh_rest.shape
    out = np.empty((n, k, 3), np.uint8)
    for j in range(k):
        shift = 8 - (SH1_BITS if j < 3 else SH_REST_BITS)
        half = (1 << shift) >> 1
        for i in range(n):
            for c in range(3):
                q = int(round(sh_rest[i, j, c] * signs[j] * 128.0)) + 128
                q = ((q + half) >> shift) << shift
                out[i, j, c] = min(max(q, 0), 255)
    return out


def _smallest_three(quats_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) u8: little-endian u32 per rotation, 2-bit index of the largest of x y z w (RUB),
    then for each other component from x up a sign bit above a 9-bit magnitude of |c|·√2."""
    q = quats_wxyz.astype(np.float64)
    xyzw = np.stack([q[:, 1], -q[:, 2], -q[:, 3], q[:, 0]], axis=1)  # RDF → RUB: y and z negated
    largest = np.argmax(np.abs(xyzw), axis=1)
    rows = np.arange(len(q))
    xyzw *= np.where(xyzw[rows, largest] < 0, -1.0, 1.0)[:, None]  # q and −q are one rotation: largest ≥ 0
    comp = np.zeros(len(q), np.uint32)
    for i in range(4):
        mag = np.minimum(np.round(np.abs(xyzw[:, i]) * np.sqrt(2.0) * 511.0), 511).astype(np.uint32)
        sign = (xyzw[:, i] < 0).astype(np.uint32)
        take = largest != i
        comp = np.where(take, (comp << np.uint32(10)) | (sign << np.uint32(9)) | mag, comp)
    comp |= largest.astype(np.uint32) << np.uint32(30)
    return comp.astype("<u4").view(np.uint8).reshape(-1, 4)
