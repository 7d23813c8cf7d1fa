"""Niantic `.spz` (read only): versions 2 and 3 (one gzip stream) and 4 (zstd streams).

v2/v3: gzip of a 16-byte header (magic "NGSP" u32, version u32, count u32, sh_degree u8,
fractional_bits u8, flags u8, reserved u8) followed by the attributes, each for every Gaussian
in turn: positions (3 × 24-bit signed fixed point, `fractional_bits` after the point), alphas
(u8, sigmoid·255), colours (3 × u8, 255·(0.5 + 0.15·f_dc) — a narrower scale than SH_C0 so that
colours beyond [0, 1] survive), scales (3 × u8, log scale = u/16 − 10), rotations (v2: x y z as
u8, (u/127.5 − 1), w ≥ 0 rebuilt; v3+: "smallest three" u32: 2-bit index of the largest
component in x y z w order, then for the others from w down to x a 9-bit magnitude of |c|·√2
and a sign bit), SH (K × 3 u8 a Gaussian, coefficient-major, RGB innermost, (u − 128)/128).
v4: an uncompressed 32-byte header (the above, then num_streams u8 in the reserved byte,
toc_offset u32, 12 reserved bytes), a table of contents at toc_offset of (compressed u64,
uncompressed u64) per stream, then the same attributes as separate zstd frames (empty ones —
SH at degree 0 — left out).

SPZ stores right-up-back (RUB) axes; 3DGS PLYs are right-down-forward (RDF, COLMAP's camera
convention). The two differ by a half turn about x, F = diag(1, −1, −1): positions become F p,
rotations F R Fᵀ (quaternion x kept, y and z negated) and SH coefficients D_l(F) c_l (a sign per
basis function).
"""

from __future__ import annotations

import gzip
import logging
import os
import struct
import zlib

import numpy as np
import zstandard

from rf.scene.errors import SceneFileError
from rf.scene.gaussians import GaussianScene, sh_rest_count
from rf.scene.sh import band_slices, sh_rotation_matrices

log = logging.getLogger(__name__)

MAGIC = 0x5053474E  # "NGSP" read as little-endian u32
GZIP_MAGIC = b"\x1f\x8b"
FLAG_ANTIALIASED = 0x1
FLAG_HAS_EXTENSIONS = 0x2
COLOR_SCALE = 0.15
F_RUB_TO_RDF = np.diag([1.0, -1.0, -1.0])


def _sh_signs_rub_to_rdf(k: int) -> np.ndarray:
    """(K,) ±1: D_l(F) of a half turn about x is diagonal, one sign per SH basis function."""
    degree = int(round(np.sqrt(k + 1))) - 1
    signs = np.ones(k, np.float32)
    for band, D in zip(band_slices(degree), sh_rotation_matrices(F_RUB_TO_RDF, degree)):
        signs[band] = np.round(np.diag(D))
    return signs


def read_spz(path: str | os.PathLike[str]) -> GaussianScene:
    with open(path, "rb") as f:
        raw = f.read()
    if raw[:2] == GZIP_MAGIC:
        try:
            payload = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise SceneFileError(path, f"corrupt or truncated gzip stream ({exc})") from None
        return _decode_v123(payload, path)
    if len(raw) >= 8 and struct.unpack_from("<I", raw)[0] == MAGIC:
        return _decode_v4(raw, path)
    raise SceneFileError(path, "not an .spz file (neither gzip nor an NGSP header)")


def _sizes(n: int, k: int, version: int) -> list[int]:
    """Byte sizes of positions, alphas, colours, scales, rotations, SH."""
    return [9 * n, n, 3 * n, 3 * n, (4 if version >= 3 else 3) * n, 3 * k * n]


def _check_header(version: int, n: int, degree: int, flags: int, path: str | os.PathLike[str]) -> int:
    if version not in (2, 3, 4):
        raise SceneFileError(path, f"unsupported .spz version {version} (2, 3 and 4 are read)")
    if degree > 3:
        raise SceneFileError(path, f".spz SH degree {degree} is not 0..3")
    if flags & FLAG_HAS_EXTENSIONS:
        # Extensions can change how SH are dequantised; refuse rather than decode wrongly.
        raise SceneFileError(path, ".spz extensions are not supported")
    if flags & FLAG_ANTIALIASED:
        # Trained with a screen-space (Mip-Splatting-style) filter that our renderers do not apply.
        log.warning("%s: .spz marked antialiased; drawn without the antialiasing filter", path)
    if n > 100_000_000:
        raise SceneFileError(path, f"corrupt .spz header: {n} Gaussians")
    return sh_rest_count(degree)


def _decode_v123(payload: bytes, path: str | os.PathLike[str]) -> GaussianScene:
    if len(payload) < 16:
        raise SceneFileError(path, f"truncated .spz: {len(payload)} bytes is shorter than the 16-byte header")
    magic, version, n, degree, frac_bits, flags, _ = struct.unpack_from("<IIIBBBB", payload)
    if magic != MAGIC:
        raise SceneFileError(path, "not an .spz file: bad magic inside the gzip stream")
    if version == 4:
        raise SceneFileError(path, "corrupt .spz: version 4 must not be gzip-wrapped")
    k = _check_header(version, n, degree, flags, path)
    sizes = _sizes(n, k, version)
    expected = 16 + sum(sizes)
    if len(payload) != expected:
        what = "truncated" if len(payload) < expected else "corrupt"
        raise SceneFileError(path, f"{what} .spz: {n} Gaussians need {expected} bytes, the stream holds {len(payload)}")
    streams, offset = [], 16
    for size in sizes:
        streams.append(np.frombuffer(payload, np.uint8, size, offset))
        offset += size
    return _unpack(streams, n, k, version, frac_bits)


def _decode_v4(raw: bytes, path: str | os.PathLike[str]) -> GaussianScene:
    if len(raw) < 32:
        raise SceneFileError(path, f"truncated .spz: {len(raw)} bytes is shorter than the 32-byte v4 header")
    _, version, n, degree, frac_bits, flags, num_streams, toc_offset = struct.unpack_from("<IIIBBBBI", raw)
    if version != 4:
        raise SceneFileError(path, f"corrupt .spz: uncompressed NGSP header of version {version} (only v4 is)")
    k = _check_header(version, n, degree, flags, path)
    sizes = [s for s in _sizes(n, k, version) if s]
    if num_streams != len(sizes):
        raise SceneFileError(path, f"corrupt .spz: {num_streams} streams, expected {len(sizes)}")
    if toc_offset < 32 or toc_offset + 16 * num_streams > len(raw):
        raise SceneFileError(path, "truncated or corrupt .spz: table of contents outside the file")
    toc = np.frombuffer(raw, "<u8", 2 * num_streams, toc_offset).reshape(num_streams, 2)
    offset = toc_offset + 16 * num_streams
    streams = []
    decompressor = zstandard.ZstdDecompressor()
    for (compressed, uncompressed), size in zip(toc.tolist(), sizes):
        if uncompressed != size:
            raise SceneFileError(path, f"corrupt .spz: a stream of {uncompressed} bytes where {size} are expected")
        if offset + compressed > len(raw):
            raise SceneFileError(path, "truncated .spz: a zstd stream runs past the end of the file")
        try:
            data = decompressor.decompress(raw[offset : offset + compressed], max_output_size=size)
        except zstandard.ZstdError as exc:
            raise SceneFileError(path, f"corrupt .spz zstd stream ({exc})") from None
        if len(data) != size:
            raise SceneFileError(path, f"corrupt .spz: a zstd stream gave {len(data)} bytes, expected {size}")
        streams.append(np.frombuffer(data, np.uint8))
        offset += compressed
    if offset != len(raw):
        raise SceneFileError(path, f"corrupt .spz: {len(raw) - offset} bytes after the last stream")
    if k == 0:
        streams.append(np.zeros(0, np.uint8))
    return _unpack(streams, n, k, version, frac_bits)


def _unpack(streams: list[np.ndarray], n: int, k: int, version: int, frac_bits: int) -> GaussianScene:
    pos_b, alpha_b, colour_b, scale_b, rot_b, sh_b = streams
    p = pos_b.reshape(n, 3, 3).astype(np.int32)  # (N, xyz, 3 little-endian bytes)
    fixed = p[..., 0] | (p[..., 1] << 8) | (p[..., 2] << 16)  # (N, 3) unsigned 24-bit
    fixed = np.where(fixed & 0x800000, fixed - (1 << 24), fixed)  # sign-extend
    means_rub = fixed.astype(np.float32) / np.float32(1 << frac_bits)

    log_scales = scale_b.reshape(n, 3).astype(np.float32) / 16.0 - 10.0
    alpha = np.clip(alpha_b.astype(np.float32) / 255.0, 0.5 / 255, 1 - 0.5 / 255)
    opacity_logits = np.log(alpha / (1 - alpha)).astype(np.float32)
    sh_dc = (colour_b.reshape(n, 3).astype(np.float32) / 255.0 - 0.5) / COLOR_SCALE

    if version >= 3:
        comp = rot_b.reshape(n, 4).astype(np.uint32)
        comp = comp[:, 0] | (comp[:, 1] << 8) | (comp[:, 2] << 16) | (comp[:, 3] << 24)  # (N,)
        largest = (comp >> 30).astype(np.intp)
        xyzw = np.zeros((n, 4), np.float32)
        # The lowest 10 bits hold the last component other than `largest` (w first), and so on up.
        for i in range(3, -1, -1):
            take = largest != i
            mag = (comp & 0x1FF).astype(np.float32) * np.float32(np.sqrt(0.5) / 511.0)
            value = np.where((comp >> 9) & 1, -mag, mag)
            xyzw[take, i] = value[take]
            comp = np.where(take, comp >> 10, comp)
        rest_sq = np.sum(xyzw * xyzw, axis=1)
        xyzw[np.arange(n), largest] = np.sqrt(np.maximum(0.0, 1.0 - rest_sq))
    else:
        xyz = rot_b.reshape(n, 3).astype(np.float32) / 127.5 - 1.0
        w = np.sqrt(np.maximum(0.0, 1.0 - np.sum(xyz * xyz, axis=1, keepdims=True)))
        xyzw = np.concatenate([xyz, w], axis=1)

    sh_rest = (sh_b.reshape(n, k, 3).astype(np.float32) - 128.0) / 128.0  # (N, K, 3)

    # RUB → RDF (see the module docstring).
    flip = np.array([1.0, -1.0, -1.0], np.float32)
    quats_wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3] * flip], axis=1).astype(np.float32)
    sh_rest = sh_rest * _sh_signs_rub_to_rdf(k)[None, :, None]
    return GaussianScene(
        (means_rub * flip).astype(np.float32), log_scales.astype(np.float32), quats_wxyz,
        opacity_logits, sh_dc.astype(np.float32), sh_rest.astype(np.float32),
    )  # fmt: skip
