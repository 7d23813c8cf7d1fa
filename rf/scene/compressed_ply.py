"""SuperSplat / PlayCanvas "compressed PLY": chunks of 256 Gaussians quantised against
per-chunk bounds.

Elements, stored back to back:
  chunk  (ceil(N/256) rows, float32): min/max x y z, min/max scale_x..z (log scales) and,
         in newer files, min/max r g b (colour = 0.5 + SH_C0·f_dc, not clipped).
  vertex (N rows, uint32): packed_position and packed_scale (11/10/11 bits, unorm, x in the top
         bits, lerped between the chunk's min and max), packed_rotation (2 bits: index of the
         largest component in w x y z order; then three 10-bit components in that order without
         the largest, each in [-1/√2, 1/√2]), packed_color (8/8/8/8 RGBA, r in the top byte;
         RGB lerped in the chunk's colour range when present, alpha = sigmoid(opacity)).
  sh     (optional, N rows, uint8 f_rest_0..): SH in the INRIA channel-major order, each byte
         n → ((n + 0.5) / 256 - 0.5) · 8, with 0 and 255 standing for the ends of [-4, 4].
"""

from __future__ import annotations

import os
from typing import BinaryIO

import numpy as np

from rf.scene.errors import SceneFileError
from rf.scene.gaussians import SH_C0, GaussianScene
from rf.scene.ply_header import PlyHeader

CHUNK_SIZE = 256
_CHUNK_BOUNDS = ["min_x", "min_y", "min_z", "max_x", "max_y", "max_z",
                 "min_scale_x", "min_scale_y", "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z"]  # fmt: skip
_CHUNK_COLOUR = ["min_r", "min_g", "min_b", "max_r", "max_g", "max_b"]
_PACKED = ["packed_position", "packed_rotation", "packed_scale", "packed_color"]


def is_compressed_ply(header: PlyHeader) -> bool:
    vertex = header.element("vertex")
    return header.element("chunk") is not None and vertex is not None and "packed_position" in vertex.names


def _unorm(value: np.ndarray, shift: int, bits: int) -> np.ndarray:
    """Unsigned `bits`-bit field at `shift` of uint32 values → float32 in [0, 1]."""
    mask = (1 << bits) - 1
    return ((value >> np.uint32(shift)) & np.uint32(mask)).astype(np.float32) / np.float32(mask)


def _lerp_111011(packed: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) uint32 11/10/11 → (N, 3) float32 between per-Gaussian bounds lo, hi (N, 3)."""
    t = np.stack([_unorm(packed, 21, 11), _unorm(packed, 11, 10), _unorm(packed, 0, 11)], axis=1)
    return lo + (hi - lo) * t


def read_compressed_ply(f: BinaryIO, header: PlyHeader, path: str | os.PathLike[str]) -> GaussianScene:
    """Decode the body of a compressed PLY whose header has been parsed; `f` is at the body."""
    chunk_el, vertex_el, sh_el = header.element("chunk"), header.element("vertex"), header.element("sh")
    assert chunk_el is not None and vertex_el is not None
    extra = [e.name for e in header.elements if e.name not in ("chunk", "vertex", "sh")]
    if extra:
        raise SceneFileError(path, f"compressed PLY with unexpected elements {extra}")
    chunk_names = set(chunk_el.names)
    has_colour = set(_CHUNK_COLOUR) <= chunk_names
    expected = set(_CHUNK_BOUNDS) | (set(_CHUNK_COLOUR) if has_colour else set())
    if chunk_names != expected:
        raise SceneFileError(
            path, f"compressed PLY chunk has {len(chunk_names)} properties, expected 12 or 18 min/max bounds"
        )
    if any(chunk_el.dtype[name].kind != "f" or chunk_el.dtype[name].itemsize != 4 for name in chunk_names):
        raise SceneFileError(path, "compressed PLY chunk bounds must be float32")
    if set(vertex_el.names) != set(_PACKED) or any(vertex_el.dtype[p].str[1:] != "u4" for p in _PACKED):
        raise SceneFileError(path, f"compressed PLY vertex must hold exactly {', '.join(_PACKED)} as uint32")
    n = vertex_el.count
    if chunk_el.count != -(-n // CHUNK_SIZE):
        raise SceneFileError(
            path, f"compressed PLY has {chunk_el.count} chunks for {n} Gaussians, expected {-(-n // CHUNK_SIZE)}"
        )
    k = 0
    if sh_el is not None:
        if sh_el.count != n:
            raise SceneFileError(path, f"compressed PLY has {sh_el.count} SH rows for {n} Gaussians")
        count = len(sh_el.names)
        if (
            count not in (9, 24, 45)
            or sh_el.names != tuple(f"f_rest_{i}" for i in range(count))
            or any(sh_el.dtype[name].str[1:] != "u1" for name in sh_el.names)
        ):
            raise SceneFileError(path, f"compressed PLY sh element must be 9, 24 or 45 uint8 f_rest_*, not {count}")
        k = count // 3

    def read(element_dtype: np.dtype, count: int) -> np.ndarray:
        data = np.fromfile(f, dtype=element_dtype, count=count)
        if data.shape[0] != count:
            raise SceneFileError(path, "truncated: the file ends inside the compressed data")
        return data

    chunks = read(chunk_el.dtype, chunk_el.count)
    vertices = read(vertex_el.dtype, n)
    sh_bytes = read(sh_el.dtype, n) if sh_el is not None else None

    owner = np.arange(n) // CHUNK_SIZE  # (N,) chunk of each Gaussian

    def bounds(names: list[str]) -> np.ndarray:  # (N, len(names)) float32, per Gaussian
        return np.stack([chunks[name].astype(np.float32) for name in names], axis=1)[owner]

    pos_lo_hi = bounds(_CHUNK_BOUNDS[0:6])
    scale_lo_hi = bounds(_CHUNK_BOUNDS[6:12])
    means = _lerp_111011(vertices["packed_position"].astype(np.uint32), pos_lo_hi[:, :3], pos_lo_hi[:, 3:])
    log_scales = _lerp_111011(vertices["packed_scale"].astype(np.uint32), scale_lo_hi[:, :3], scale_lo_hi[:, 3:])

    rot = vertices["packed_rotation"].astype(np.uint32)
    norm = np.float32(np.sqrt(2.0))  # components span [-1/√2, 1/√2]
    small = np.stack([(_unorm(rot, s, 10) - 0.5) * norm for s in (20, 10, 0)], axis=1)  # (N, 3)
    largest = (rot >> np.uint32(30)).astype(np.intp)  # (N,) index in w x y z
    big = np.sqrt(np.maximum(0.0, 1.0 - np.sum(small * small, axis=1)))  # (N,)
    # The three small components fill the slots other than `largest`, in order.
    slots = np.array([[j for j in range(4) if j != i] for i in range(4)], dtype=np.intp)  # (4, 3)
    quats = np.empty((n, 4), np.float32)
    rows = np.arange(n)[:, None]
    quats[rows, slots[largest]] = small
    quats[np.arange(n), largest] = big

    colour = vertices["packed_color"].astype(np.uint32)
    rgb = np.stack([_unorm(colour, s, 8) for s in (24, 16, 8)], axis=1)  # (N, 3) in [0, 1]
    if has_colour:
        col_lo_hi = bounds(_CHUNK_COLOUR)
        rgb = col_lo_hi[:, :3] + (col_lo_hi[:, 3:] - col_lo_hi[:, :3]) * rgb
    sh_dc = ((rgb - 0.5) / np.float32(SH_C0)).astype(np.float32)
    alpha = np.clip(_unorm(colour, 0, 8), 1e-6, 1 - 1e-6)  # keep the logit finite for 0 and 255
    opacity_logits = (-np.log(1.0 / alpha - 1.0)).astype(np.float32)

    sh_rest = np.zeros((n, k, 3), np.float32)
    if sh_bytes is not None:
        q = np.stack([sh_bytes[f"f_rest_{i}"] for i in range(3 * k)], axis=1).astype(np.float32)  # (N, 3K)
        q = np.where(q == 0, 0.0, np.where(q == 255, 1.0, (q + 0.5) / 256.0))
        # Channel-major (N, 3, K) → coefficient-major (N, K, 3).
        sh_rest = ((q - 0.5) * 8.0).astype(np.float32).reshape(n, 3, k).transpose(0, 2, 1).copy()
    return GaussianScene(means.astype(np.float32), log_scales.astype(np.float32), quats, opacity_logits, sh_dc, sh_rest)
