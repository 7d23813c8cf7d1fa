"""The one error type every 3DGS file reader and writer raises."""

from __future__ import annotations

import os


class SceneFileError(ValueError):
    """A 3DGS file that cannot be read or written: corrupt, truncated, unknown or unsupported.

    The message always starts with the file's path, then names the problem, e.g.
    ``scene.ply: truncated: the header declares 1000 vertices (248000 bytes), the file holds 1200``.
    """

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
