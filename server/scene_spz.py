"""The served scene as `.spz` bytes: encoded once on first request, then reused with its ETag."""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import threading
import time

from rf.scene.gaussians import GaussianScene
from rf.scene.spz_writer import encode_spz

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class EncodedScene:
    data: bytes
    etag: str  # a strong ETag, quoted


class SceneSpzCache:
    """One encoding of the runtime's scene, which is loaded once and never mutated."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._encoded: EncodedScene | None = None

    def get(self, scene: GaussianScene) -> EncodedScene:
        """Blocking (seconds for a large scene): call from a worker thread."""
        with self._lock:
            if self._encoded is None:
                started = time.perf_counter()
                # The first XR page waits for this: gzip level 1 is ~2.5x faster than 6 for ~5 % more bytes.
                data = encode_spz(scene, compresslevel=1)
                encode_s = time.perf_counter() - started
                self._encoded = EncodedScene(data, '"' + hashlib.sha256(data).hexdigest()[:32] + '"')
                log.info("scene.spz: %d Gaussians in %.1f MB (%.1f B each), encoded in %.1f s",
                         scene.count, len(data) / 1e6, len(data) / max(scene.count, 1), encode_s)
            return self._encoded
