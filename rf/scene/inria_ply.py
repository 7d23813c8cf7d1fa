"""INRIA 3DGS PLY (the trainer's own output): read and write, exact in float32.

Layout (one `vertex` element, float32 properties): `x y z [nx ny nz] f_dc_0..2
[f_rest_0..3K-1] opacity scale_0..2 rot_0..3`. `f_rest` is channel-major (all red coefficients,
then green, then blue), while `GaussianScene.sh_rest` is coefficient-major with RGB innermost.
Properties are located by name, so any order and any extra properties are accepted.

The body is read in blocks of rows into preallocated float32 arrays: peak memory is the scene
itself plus one block, and no second copy of the whole file is ever held.
"""

from __future__ import annotations

import os
import re
from typing import BinaryIO

import numpy as np
from numpy.lib import recfunctions

from rf.scene.errors import SceneFileError
from rf.scene.gaussians import GaussianScene, sh_degree_from_rest_count, sh_rest_count
from rf.scene.ply_header import PlyHeader, format_header

BLOCK_BYTES = 16 << 20  # rows are read this many bytes at a time
_REQUIRED = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
             "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")  # fmt: skip
_F_REST = re.compile(r"f_rest_(\d+)$")


def _columns(names: tuple[str, ...], wanted: list[str]) -> np.ndarray:
    """(len(wanted),) column indices of the `wanted` properties among `names`."""
    return np.array([names.index(w) for w in wanted], dtype=np.intp)


def read_inria_ply(
    f: BinaryIO, header: PlyHeader, path: str | os.PathLike[str], max_sh_degree: int = 3
) -> GaussianScene:
    """Read the body of an INRIA PLY whose header has been parsed; `f` is at the body."""
    vertex = header.element("vertex")
    if vertex is None:
        raise SceneFileError(path, "PLY has no 'vertex' element")
    names = vertex.names
    missing = [p for p in _REQUIRED if p not in names]
    if missing:
        raise SceneFileError(path, f"not a 3DGS PLY: vertex lacks properties {', '.join(missing)}")
    rest_ids = sorted(int(m.group(1)) for n in names if (m := _F_REST.match(n)))
    if rest_ids != list(range(len(rest_ids))) or len(rest_ids) % 3:
        raise SceneFileError(path, f"f_rest properties are not f_rest_0..f_rest_(3K-1): {len(rest_ids)} found")
    try:
        degree = sh_degree_from_rest_count(len(rest_ids) // 3)
    except ValueError:
        raise SceneFileError(path, f"{len(rest_ids)} f_rest properties is not SH degree 0..3 (0, 9, 24 or 45)") from None
    k_file = sh_rest_count(degree)
    keep = min(degree, max_sh_degree)
    k_keep = sh_rest_count(keep)

    n = vertex.count
    means = np.empty((n, 3), np.float32)
    log_scales = np.empty((n, 3), np.float32)
    quats = np.empty((n, 4), np.float32)
    opacity = np.empty((n,), np.float32)
    sh_dc = np.empty((n, 3), np.float32)
    sh_rest = np.empty((n, k_keep, 3), np.float32)

    xyz = _columns(names, ["x", "y", "z"])
    dc = _columns(names, ["f_dc_0", "f_dc_1", "f_dc_2"])
    scl = _columns(names, ["scale_0", "scale_1", "scale_2"])
    rot = _columns(names, ["rot_0", "rot_1", "rot_2", "rot_3"])
    op = _columns(names, ["opacity"])[0]
    # rest[k, c] = column of f_rest_{c*K + k}: channel-major in the file → (K, 3) in memory.
    rest = np.array(
        [[names.index(f"f_rest_{c * k_file + k}") for c in range(3)] for k in range(k_keep)], dtype=np.intp
    ).reshape(k_keep, 3)

    rows_per_block = max(1, BLOCK_BYTES // vertex.dtype.itemsize)
    buffer = np.empty(min(n, rows_per_block), dtype=vertex.dtype)
    for start in range(0, n, rows_per_block):
        stop = min(n, start + rows_per_block)
        block = buffer[: stop - start]
        got = f.readinto(memoryview(block).cast("B"))
        if got != block.nbytes:
            raise SceneFileError(path, f"truncated: vertex data ends after {start + got // vertex.dtype.itemsize} of {n} rows")
        # A view when every property is float32 (the INRIA case), a converted copy otherwise.
        cols = recfunctions.structured_to_unstructured(block, dtype=np.float32, copy=False)  # (B, P)
        # np.take with `out` gathers straight into the result (fancy indexing would allocate).
        np.take(cols, xyz, axis=1, out=means[start:stop])
        np.take(cols, dc, axis=1, out=sh_dc[start:stop])
        np.take(cols, scl, axis=1, out=log_scales[start:stop])
        np.take(cols, rot, axis=1, out=quats[start:stop])
        np.take(cols, op, axis=1, out=opacity[start:stop])
        if k_keep:
            np.take(cols, rest, axis=1, out=sh_rest[start:stop])  # (B, K, 3)
    return GaussianScene(means, log_scales, quats, opacity, sh_dc, sh_rest)


def inria_dtype(sh_degree: int, normals: bool = True) -> np.dtype:
    """The structured float32 row of an INRIA PLY of this SH degree."""
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals else [])
    names += ["f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(3 * sh_rest_count(sh_degree))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return np.dtype([(name, "<f4") for name in names])


def write_inria_ply(scene: GaussianScene, f: BinaryIO, normals: bool = True) -> None:
    """Write `scene` as an INRIA PLY (normals written as zeros, as the trainer does)."""
    dtype = inria_dtype(scene.sh_degree, normals)
    f.write(format_header([("vertex", scene.count, dtype)]))
    n, k = scene.count, scene.sh_rest.shape[1]
    width = len(dtype.names or ())
    o = 6 if normals else 3
    rows_per_block = max(1, BLOCK_BYTES // dtype.itemsize)
    for start in range(0, n, rows_per_block):
        stop = min(n, start + rows_per_block)
        rows = np.zeros((stop - start, width), np.float32)  # (B, P)
        rows[:, 0:3] = scene.means[start:stop]
        rows[:, o : o + 3] = scene.sh_dc[start:stop]
        # (B, K, 3) coefficient-major → (B, 3, K) channel-major, flattened into f_rest_*.
        rows[:, o + 3 : o + 3 + 3 * k] = scene.sh_rest[start:stop].transpose(0, 2, 1).reshape(stop - start, 3 * k)
        p = o + 3 + 3 * k
        rows[:, p] = scene.opacity_logits[start:stop]
        rows[:, p + 1 : p + 4] = scene.log_scales[start:stop]
        rows[:, p + 4 : p + 8] = scene.quats_wxyz[start:stop]
        f.write(rows.tobytes())
