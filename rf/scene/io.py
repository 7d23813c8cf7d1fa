"""Load and save 3DGS scenes in any supported format.

    load_scene(path)        .ply (INRIA or SuperSplat compressed), .splat, .spz
    save_scene(scene, path) .ply (INRIA), .splat

Every problem with a file — unknown extension, bad magic, corrupt header, truncation, wrong
property counts, unreadable path — raises `SceneFileError` naming the file; a scene is either
returned whole or not at all. Writes go to a temporary file that replaces the target only once
complete, so a failed save leaves an existing file untouched.
"""

from __future__ import annotations

import os
import pathlib
import tempfile

from rf.scene.compressed_ply import is_compressed_ply, read_compressed_ply
from rf.scene.errors import SceneFileError
from rf.scene.gaussians import GaussianScene
from rf.scene.inria_ply import read_inria_ply, write_inria_ply
from rf.scene.ply_header import check_body_size, read_header
from rf.scene.splat_format import read_splat, write_splat
from rf.scene.spz import read_spz

__all__ = ["READ_EXTENSIONS", "WRITE_EXTENSIONS", "SceneFileError", "load_scene", "save_scene"]

READ_EXTENSIONS = (".ply", ".splat", ".spz")
WRITE_EXTENSIONS = (".ply", ".splat")


def load_scene(path: str | os.PathLike[str], max_sh_degree: int = 3) -> GaussianScene:
    """Read a 3DGS file, chosen by extension and checked by content.

    `max_sh_degree` drops higher SH bands while reading (0 for DC colour only, e.g. for viser,
    which draws view-independent colour); it saves time and memory on large INRIA PLYs.
    """
    ext = pathlib.Path(path).suffix.lower()
    if ext not in READ_EXTENSIONS:
        raise SceneFileError(path, f"unknown 3DGS file extension {ext or '(none)'!r}; readable: {', '.join(READ_EXTENSIONS)}")
    if not 0 <= max_sh_degree <= 3:
        raise ValueError(f"max_sh_degree must be 0..3, not {max_sh_degree}")
    try:
        if ext == ".ply":
            scene = _load_ply(path, max_sh_degree)
        elif ext == ".splat":
            scene = read_splat(path)
        else:
            scene = read_spz(path)
    except OSError as exc:
        raise SceneFileError(path, f"cannot read: {exc.strerror or exc}") from None
    if scene.sh_degree > max_sh_degree:
        scene = GaussianScene(
            scene.means, scene.log_scales, scene.quats_wxyz, scene.opacity_logits, scene.sh_dc,
            scene.sh_rest[:, : (max_sh_degree + 1) ** 2 - 1].copy(),
        )  # fmt: skip
    return scene


def _load_ply(path: str | os.PathLike[str], max_sh_degree: int) -> GaussianScene:
    with open(path, "rb") as f:
        header = read_header(f, path)
        check_body_size(header, os.fstat(f.fileno()).st_size, path)
        if is_compressed_ply(header):
            return read_compressed_ply(f, header, path)
        return read_inria_ply(f, header, path, max_sh_degree)


def save_scene(scene: GaussianScene, path: str | os.PathLike[str]) -> None:
    """Write by extension: `.ply` (INRIA, float32, exact round trip) or `.splat` (DC only)."""
    target = pathlib.Path(path)
    ext = target.suffix.lower()
    if ext not in WRITE_EXTENSIONS:
        raise SceneFileError(path, f"cannot write 3DGS files with extension {ext or '(none)'!r}; writable: {', '.join(WRITE_EXTENSIONS)}")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise SceneFileError(path, f"cannot write: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; a written scene gets what open() would
        with os.fdopen(fd, "wb") as f:
            if ext == ".ply":
                write_inria_ply(scene, f)
            else:
                write_splat(scene, f)
        os.replace(tmp_name, target)
    except OSError as exc:
        raise SceneFileError(path, f"cannot write: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)


def _umask() -> int:
    """The process umask (reading it means setting it: set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
