"""Files only their owner may read: recordings, study results, keys.

A recording holds the robot's camera (people, places); a results file holds participants' data.
They are written 0600 whatever the umask, and a file that already exists with wider permissions
(written by an older version, or by hand) is narrowed to 0600 when it is opened again.
"""

from __future__ import annotations

import os
import pathlib
from typing import BinaryIO, TextIO

PRIVATE_MODE = 0o600


def open_private(path: pathlib.Path, mode: str) -> BinaryIO | TextIO:
    """`open(path, mode)` for "xb" (create, never overwrite), "a"/"ab" (append) or "w"/"wb", the
    file owner-only (0600), narrowed first if it existed with wider permissions."""
    flags = {"x": os.O_CREAT | os.O_EXCL, "a": os.O_CREAT | os.O_APPEND, "w": os.O_CREAT | os.O_TRUNC}[mode[0]]
    fd = os.open(path, flags | os.O_WRONLY | getattr(os, "O_CLOEXEC", 0), PRIVATE_MODE)
    try:
        os.fchmod(fd, PRIVATE_MODE)  # the mode above applies only to a file this call created
        return os.fdopen(fd, mode, **({} if "b" in mode else {"newline": ""}))
    except BaseException:
        os.close(fd)
        raise
