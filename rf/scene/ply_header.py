"""Binary PLY headers: parse the element/property declarations into numpy structured dtypes.

Only what 3DGS files use is accepted: binary (little- or big-endian) bodies whose elements have
scalar properties. ASCII bodies and list properties are refused with a `SceneFileError`.
"""

from __future__ import annotations

import dataclasses
import os
from typing import BinaryIO

import numpy as np

from rf.scene.errors import SceneFileError

MAX_HEADER_BYTES = 1 << 20  # a 3DGS header is ~2 KB; anything this long is not a PLY header

_PLY_TYPES = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}  # fmt: skip
_NUMPY_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
                 "i4": "int", "u4": "uint", "f4": "float", "f8": "double"}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    dtype: np.dtype  # structured, one field per property, in file order and byte order

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.dtype.names or ())

    @property
    def nbytes(self) -> int:
        return self.count * self.dtype.itemsize


@dataclasses.dataclass(frozen=True)
class PlyHeader:
    elements: tuple[PlyElement, ...]
    header_bytes: int  # offset of the body
    comments: tuple[str, ...]

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)

    @property
    def body_bytes(self) -> int:
        return sum(e.nbytes for e in self.elements)


def read_header(f: BinaryIO, path: str | os.PathLike[str]) -> PlyHeader:
    """Parse the header at the start of `f`, leaving `f` positioned at the body."""
    raw = b""
    while b"end_header" not in raw:
        block = f.read(4096)
        if not block:
            break
        raw += block
        if len(raw) > MAX_HEADER_BYTES:
            raise SceneFileError(path, "corrupt PLY header: no end_header in the first 1 MiB")
    if not raw.startswith(b"ply"):
        raise SceneFileError(path, "not a PLY file (it does not start with 'ply')")
    end = raw.find(b"end_header")
    if end < 0:
        raise SceneFileError(path, "truncated or corrupt PLY header: no end_header line")
    newline = raw.find(b"\n", end)
    if newline < 0:
        raise SceneFileError(path, "truncated PLY header: nothing after end_header")
    header_bytes = newline + 1
    try:
        text = raw[:end].decode("ascii")
    except UnicodeDecodeError:
        raise SceneFileError(path, "corrupt PLY header: non-ASCII bytes before end_header") from None
    header = _parse_lines(text.splitlines()[1:], header_bytes, path)
    f.seek(header_bytes)
    return header


def _parse_lines(lines: list[str], header_bytes: int, path: str | os.PathLike[str]) -> PlyHeader:
    byte_order: str | None = None
    comments: list[str] = []
    # Elements being built: (name, count, [(property, numpy type)]).
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for number, line in enumerate(lines, start=2):
        words = line.split()
        if not words or words[0] in ("obj_info",):
            continue
        keyword = words[0]
        if keyword == "comment":
            comments.append(line[len("comment"):].strip())
        elif keyword == "format":
            if len(words) != 3:
                raise SceneFileError(path, f"corrupt PLY header line {number}: {line!r}")
            if words[1] == "binary_little_endian":
                byte_order = "<"
            elif words[1] == "binary_big_endian":
                byte_order = ">"
            elif words[1] == "ascii":
                raise SceneFileError(path, "ASCII PLY bodies are not supported (3DGS files are binary)")
            else:
                raise SceneFileError(path, f"unknown PLY format {words[1]!r}")
        elif keyword == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise SceneFileError(path, f"corrupt PLY header line {number}: {line!r}")
            elements.append((words[1], int(words[2]), []))
        elif keyword == "property":
            if not elements:
                raise SceneFileError(path, f"corrupt PLY header line {number}: property before any element")
            if len(words) >= 2 and words[1] == "list":
                raise SceneFileError(path, f"list property in element {elements[-1][0]!r} is not supported")
            if len(words) != 3 or words[1] not in _PLY_TYPES:
                raise SceneFileError(path, f"corrupt PLY header line {number}: {line!r}")
            props = elements[-1][2]
            if any(name == words[2] for name, _ in props):
                raise SceneFileError(path, f"property {words[2]!r} declared twice in element {elements[-1][0]!r}")
            props.append((words[2], _PLY_TYPES[words[1]]))
        else:
            raise SceneFileError(path, f"corrupt PLY header line {number}: unknown keyword {keyword!r}")
    if byte_order is None:
        raise SceneFileError(path, "corrupt PLY header: no format line")
    built = tuple(
        PlyElement(name, count, np.dtype([(p, byte_order + t) for p, t in props]))
        for name, count, props in elements
    )
    return PlyHeader(built, header_bytes, tuple(comments))


def check_body_size(header: PlyHeader, file_bytes: int, path: str | os.PathLike[str]) -> None:
    """Refuse a body shorter or longer than the header declares (truncation, wrong properties)."""
    expected = header.header_bytes + header.body_bytes
    declared = ", ".join(f"{e.count} {e.name} × {e.dtype.itemsize} B" for e in header.elements)
    if file_bytes < expected:
        raise SceneFileError(
            path, f"truncated: the header declares {declared} ({expected} bytes in all), the file holds {file_bytes}"
        )
    if file_bytes > expected:
        raise SceneFileError(
            path,
            f"{file_bytes - expected} bytes more than the header declares ({declared}): "
            "the property list does not match the data",
        )


def format_header(elements: list[tuple[str, int, np.dtype]], comments: tuple[str, ...] = ()) -> bytes:
    """A binary little-endian header for elements given as (name, count, structured dtype)."""
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    for name, count, dtype in elements:
        lines.append(f"element {name} {count}")
        for field in dtype.names or ():
            lines.append(f"property {_NUMPY_TO_PLY[dtype[field].str[1:]]} {field}")
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")
