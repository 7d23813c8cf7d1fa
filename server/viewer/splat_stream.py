"""The splat scene, sent to each 3D view on its own: a preview first, then the whole scene.

A 727k-Gaussian scene is one 23 MB viser message (32 B per Gaussian): nine seconds of a 20 Mbit/s
link before a new or reconnecting view shows anything. So each client gets its own splat node:
first a preview of `scene_preview_gaussians` (80k is 2.6 MB: each voxel's most important Gaussian,
grown to cover the ones it stands for, `rf.scene.viser_arrays.preview`), then, once the browser
has it, the whole scene under the same node name, which replaces the preview. "Once the browser
has it" is a round trip behind the preview on the same websocket: a localStorage read (viser's
`LocalStorageHandle.get_item`), which the browser answers even where its storage is blocked, and
only after every message before it has arrived.

A view may also be kept on the preview (`set_detail`, the console's "whole scene" box): on a slow
link it then never waits for the whole scene. (It does not render faster: in software WebGL a
frame of the 200k maze took 2.1-3.7 s whole and 3.1-5.9 s on the preview, whose larger splats
cover as many pixels.)

Each client is served by a short-lived thread (the wait is the client's network, seconds on a slow
link), which never touches another client's node. Until the whole scene has arrived, the client
gets no live cloud (`loading`): one sent behind the scene would sit in the socket buffers and
arrive seconds old, with more queued behind it.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Literal

import viser

from rf.scene.viser_arrays import ViserSplats, preview

log = logging.getLogger(__name__)

NODE = "/scene/splats"
DELIVERY_TIMEOUT_S = 60.0  # a view that never confirms its splats is sent the next stage after this
Detail = Literal["whole", "preview"]


class SplatStream:
    def __init__(self, preview_gaussians: int, pack_scale: float, visible: Callable[[], bool]) -> None:
        self._preview_gaussians = preview_gaussians
        self._pack_scale = pack_scale
        self._visible = visible  # the splats layer, read when a node is added
        self._lock = threading.Lock()
        self._full: ViserSplats | None = None  # packed for viser (see `set_scene`)
        self._preview: ViserSplats | None = None
        self._clients: dict[int, viser.ClientHandle] = {}
        self._detail: dict[int, Detail] = {}  # what each client is to show
        self._shown: dict[int, ViserSplats] = {}  # what its browser has confirmed (of the current scene)
        self._handles: dict[int, viser.GaussianSplatHandle] = {}
        self._latest_send: dict[int, int] = {}  # client id → number of its newest send: older ones stop
        self._loading: dict[int, int] = {}  # client id → sends of splats on their way to it

    def set_scene(self, splats: ViserSplats) -> None:
        """Show `splats` (world frame) in every view, now and on connect. viser packs covariances as
        float16, whose smallest normal value (6e-5 m²) would zero centimetre-sized Gaussians: they
        are packed scaled up by `pack_scale` and the node scales them back down."""
        s = self._pack_scale
        packed = ViserSplats(splats.centers * s, splats.covariances * (s * s), splats.rgbs, splats.opacities)
        first = preview(packed, self._preview_gaussians) if self._preview_gaussians > 0 else packed
        with self._lock:
            self._full, self._preview = packed, first
            self._shown.clear()
            clients = list(self._clients.values())
        for client in clients:
            self._start(client)

    def add_client(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._clients[client.client_id] = client
            self._detail[client.client_id] = "whole"
        self._start(client)

    def remove_client(self, client_id: int) -> None:
        with self._lock:
            for per_client in (self._clients, self._detail, self._shown, self._handles, self._latest_send):
                per_client.pop(client_id, None)  # its send, if any, ends at its next check

    def set_detail(self, client_id: int, detail: Detail) -> None:
        """Show this client the whole scene, or only the preview (which a slow link carries in a
        second or two). KeyError for a client not connected."""
        if detail not in ("whole", "preview"):
            raise ValueError(f"splat detail must be 'whole' or 'preview', not {detail!r}")
        with self._lock:
            client = self._clients[client_id]
            if self._detail[client_id] == detail:
                return
            self._detail[client_id] = detail
        self._start(client)

    def detail(self, client_id: int) -> Detail:
        with self._lock:
            return self._detail.get(client_id, "whole")

    def loading(self, client_id: int) -> bool:
        """Splats are on their way to this client: a live cloud sent now would wait behind them in
        the socket buffers (seconds on a slow link) and arrive stale."""
        with self._lock:
            return self._loading.get(client_id, 0) > 0

    def progress(self, client_id: int) -> tuple[int, int]:
        """(Gaussians this client's browser has confirmed, Gaussians in the scene)."""
        with self._lock:
            shown = self._shown.get(client_id)
            return 0 if shown is None else len(shown), 0 if self._full is None else len(self._full)

    def handles(self) -> list[viser.GaussianSplatHandle]:
        """Every view's splat node now (for the layer toggle)."""
        with self._lock:
            return list(self._handles.values())

    def _start(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        with self._lock:
            if self._full is None or cid not in self._clients:
                return
            shown, first, full = self._shown.get(cid), self._preview, self._full
            if self._detail[cid] == "preview":
                stages = [] if shown is first else [first]
            else:  # the preview first while nothing shows yet: something within seconds on a slow link
                stages = ([first] if shown is None and first is not full else []) + ([] if shown is full else [full])
            send = self._latest_send[cid] = self._latest_send.get(cid, 0) + 1  # older sends stop
            if not stages:
                return
            self._loading[cid] = self._loading.get(cid, 0) + 1
        threading.Thread(target=self._send, args=(client, send, stages), name=f"viewer-splats-{cid}", daemon=True).start()

    def _send(self, client: viser.ClientHandle, send: int, stages: list[ViserSplats]) -> None:
        cid = client.client_id
        try:
            for splats in stages:
                if not self._current(cid, send):
                    return  # a newer send for this view (another scene or detail), or the view is gone
                # Packing 23 MB takes a while: not under the lock, which the live-cloud sender asks.
                handle = client.scene.add_gaussian_splats(
                    NODE, centers=splats.centers, covariances=splats.covariances, rgbs=splats.rgbs,
                    opacities=splats.opacities, scale=1.0 / self._pack_scale, visible=self._visible(),
                )
                with self._lock:
                    if cid in self._clients:
                        self._handles[cid] = handle
                if handle.visible != self._visible():  # the layer toggled while it was packed
                    handle.visible = self._visible()
                client.flush()
                if not self._delivered(client):
                    return
                with self._lock:
                    if self._latest_send.get(cid) == send:
                        self._shown[cid] = splats
        except Exception:  # a view that went away mid-send, or a bad scene: that view only
            log.exception("sending the splats to view %d failed", cid)
        finally:
            with self._lock:
                left = self._loading.pop(cid, 1) - 1
                if left > 0:
                    self._loading[cid] = left

    def _current(self, cid: int, send: int) -> bool:
        with self._lock:
            return self._latest_send.get(cid) == send and cid in self._clients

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
