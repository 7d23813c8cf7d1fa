"""The splat scene, sent to each 3D view on its own: a preview first, then the whole scene.

A 727k-Gaussian scene is one 23 MB viser message (32 B per Gaussian): nine seconds of a 20 Mbit/s
link before a new or reconnecting view shows anything. So each client gets its own splat node:
first a preview of `scene_preview_gaussians` (80k is 2.6 MB: each voxel's most important Gaussian,
grown to cover the ones it stands for, `rf.scene.viser_arrays.preview`), then, once the browser
has it, the whole scene under the same node name, which replaces the preview. "Once the browser
has it" is a round trip behind the preview on the same websocket: a
localStorage read (viser's `LocalStorageHandle.get_item`), which the browser answers even where
its storage is blocked, and only after every message before it has arrived.

Each client is served by a short-lived thread (the wait is the client's network, seconds on a slow
link), which never touches another client's node. Until the whole scene has arrived, the client
gets no live cloud (`loading`): one sent behind the scene would sit in the socket buffers and
arrive seconds old, with more queued behind it.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable

import viser

from rf.scene.viser_arrays import ViserSplats, preview

log = logging.getLogger(__name__)

NODE = "/scene/splats"
DELIVERY_TIMEOUT_S = 60.0  # a view that never confirms the preview gets the whole scene after this


class SplatStream:
    def __init__(self, preview_gaussians: int, pack_scale: float, visible: Callable[[], bool]) -> None:
        self._preview_gaussians = preview_gaussians
        self._pack_scale = pack_scale
        self._visible = visible  # the splats layer, read when a node is added
        self._lock = threading.Lock()
        self._full: ViserSplats | None = None  # packed for viser (see `set_scene`)
        self._preview: ViserSplats | None = None
        self._generation = 0  # bumped by every new scene: a send for an older one stops
        self._clients: dict[int, viser.ClientHandle] = {}
        self._handles: dict[int, viser.GaussianSplatHandle] = {}
        self._loading: dict[int, int] = {}  # client id → sends of splats on their way to it
        self._arrived: dict[int, int] = {}  # client id → Gaussians its browser has confirmed

    def set_scene(self, splats: ViserSplats) -> None:
        """Show `splats` (world frame) in every view, now and on connect. viser packs covariances as
        float16, whose smallest normal value (6e-5 m²) would zero centimetre-sized Gaussians: they
        are packed scaled up by `pack_scale` and the node scales them back down."""
        s = self._pack_scale
        packed = ViserSplats(splats.centers * s, splats.covariances * (s * s), splats.rgbs, splats.opacities)
        first = preview(packed, self._preview_gaussians) if self._preview_gaussians > 0 else packed
        with self._lock:
            self._full, self._preview = packed, first
            self._generation += 1
            clients = list(self._clients.values())
        for client in clients:
            self._start(client)

    def add_client(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._clients[client.client_id] = client
        self._start(client)

    def remove_client(self, client_id: int) -> None:
        with self._lock:
            self._clients.pop(client_id, None)
            self._handles.pop(client_id, None)  # its send, if any, ends at its next check
            self._arrived.pop(client_id, None)

    def loading(self, client_id: int) -> bool:
        """Splats are on their way to this client: a live cloud sent now would wait behind them in
        the socket buffers (seconds on a slow link) and arrive stale."""
        with self._lock:
            return self._loading.get(client_id, 0) > 0

    def progress(self, client_id: int) -> tuple[int, int]:
        """(Gaussians this client's browser has confirmed, Gaussians in the scene)."""
        with self._lock:
            return self._arrived.get(client_id, 0), 0 if self._full is None else len(self._full)

    def handles(self) -> list[viser.GaussianSplatHandle]:
        """Every view's splat node now (for the layer toggle)."""
        with self._lock:
            return list(self._handles.values())

    def _start(self, client: viser.ClientHandle) -> None:
        with self._lock:
            generation, scene = self._generation, self._full
        if scene is None:
            return
        threading.Thread(target=self._send, args=(client, generation), name=f"viewer-splats-{client.client_id}",
                         daemon=True).start()

    def _send(self, client: viser.ClientHandle, generation: int) -> None:
        with self._lock:
            self._loading[client.client_id] = self._loading.get(client.client_id, 0) + 1
        try:
            stages = (self._preview, self._full) if self._preview is not self._full else (self._full,)
            for splats in stages:
                with self._lock:
                    if generation != self._generation or client.client_id not in self._clients:
                        return  # a newer scene, or the view is gone
                    handle = client.scene.add_gaussian_splats(
                        NODE, centers=splats.centers, covariances=splats.covariances, rgbs=splats.rgbs,
                        opacities=splats.opacities, scale=1.0 / self._pack_scale, visible=self._visible(),
                    )
                    self._handles[client.client_id] = handle
                client.flush()
                if not self._delivered(client):
                    return
                with self._lock:
                    if generation == self._generation:
                        self._arrived[client.client_id] = len(splats)
        except Exception:  # a view that went away mid-send, or a bad scene: that view only
            log.exception("sending the splats to view %d failed", client.client_id)
        finally:
            with self._lock:
                left = self._loading.pop(client.client_id, 1) - 1
                if left > 0:
                    self._loading[client.client_id] = left

    def _delivered(self, client: viser.ClientHandle) -> bool:
        """Wait until the browser has every message sent to it so far; False if it left."""
        try:
            client.local_storage.get_item("rf-scene-delivered", timeout=DELIVERY_TIMEOUT_S)
        except TimeoutError:
            log.warning("view %d did not confirm its splats in %.0f s: going on", client.client_id, DELIVERY_TIMEOUT_S)
        except RuntimeError:  # it answered that storage is blocked (still an answer), or it left
            pass
        with self._lock:
            return client.client_id in self._clients
