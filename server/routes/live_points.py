"""/api/v1/live/points: the live fused cloud as binary messages (`rf.fusion.cloud_packet`).

With several robots (`server.fleet`) the cloud is every robot's, combined, each robot's points
tinted toward its colour. Watch-only, like the viewer: no token, nothing it receives moves the robot. Each connection
gets the newest cloud when it is ready to take one (latest wins: a slow client skips frames, it
never queues them), within two budgets: its own point budget (`?max_points=`, default
`DEFAULT_POINT_BUDGET`, newest frame first: what the headset can draw; a JSON text message
`{"max_points": N}` changes it later), and its link's bytes per second (`rf.fusion.view_budget`,
as the 3D view's: `viewer.max_mbps` at most (beyond loopback), less when its sends show a slower
link; near field first; the connection paced to it). A page beyond loopback gets its messages
deflated (`DEFLATE_LEVEL`, in the worker thread that encodes them). A bad budget is answered with
a JSON error message and the close code 1008.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging

import numpy as np

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from rf.fusion.cloud_packet import BYTES_PER_POINT, encode_cloud, select_points
from rf.fusion.live_cloud import LiveCloud
from rf.fusion.view_budget import ViewBudget
from rf.fusion.view_thinning import thin_near_first
from server.pacing import pacing_of
from server.routes.ws_frames import parse_json, receive_text
from server.security import is_loopback_client

log = logging.getLogger(__name__)
DEFLATE_LEVEL = 1  # for a remote page: 8 → 3.9 B a point on a real frame, ~8 ms a 60k-point frame (bench_xr)
router = APIRouter()
DEFAULT_POINT_BUDGET = 100_000
MAX_POINT_BUDGET = 500_000


def parse_budget(value: object) -> int:
    """A point budget 1..MAX_POINT_BUDGET; ValueError naming the problem otherwise."""
    if isinstance(value, str):
        value = value.strip()
        if not value.isdigit():
            raise ValueError(f"max_points must be a whole number, got {value!r}")
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_POINT_BUDGET:
        raise ValueError(f"max_points must be 1..{MAX_POINT_BUDGET}, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class LinkThinning:
    """The byte budget's cut: at most `max_points`, near field (`near_m` of the camera) first."""

    max_points: int
    near_m: float
    far_voxel_start_m: float


def cloud_message(cloud: LiveCloud, budget: int, seq: int, highlight_changes: bool = True,
                  link: LinkThinning | None = None, deflate: bool = False) -> tuple[bytes, int]:
    """The binary message of `cloud` within `budget` points (and `link`'s cut), new points
    highlighted when asked, deflated when asked; and how many points it holds."""
    keep = select_points(cloud.age_frames, budget)
    colors = cloud.display_colors(highlight_changes)
    points, colors = (cloud.points_world, colors) if keep is None else (cloud.points_world[keep], colors[keep])
    if link is not None:
        camera_world = np.asarray(cloud.T_world_camera.translation(), np.float32)
        cut = thin_near_first(points, camera_world, link.max_points, link.near_m, link.far_voxel_start_m).keep
        points, colors = (points, colors) if cut is None else (points[cut], colors[cut])
    return encode_cloud(points, colors, cloud.stamp_s, seq, DEFLATE_LEVEL if deflate else None), len(points)


class _Client:
    def __init__(self, websocket: WebSocket, budget: int, highlight_changes, link_budget: ViewBudget,
                 near_m: float, far_voxel_start_m: float, deflate: bool) -> None:
        self.ws = websocket
        self.deflate = deflate
        self.highlight_changes = highlight_changes  # () -> bool, asked per message
        self.budget = budget
        self.link_budget = link_budget
        self.pacing = pacing_of(websocket)  # the connection paced to the link budget (server.pacing)
        self._near_m, self._far_voxel_start_m = near_m, far_voxel_start_m
        self.fresh = asyncio.Event()
        self.latest: tuple[int, LiveCloud] | None = None  # (seq, cloud), the newest not yet sent
        self._loop = asyncio.get_running_loop()
        self._count = 0

    def on_cloud(self, cloud: LiveCloud) -> None:
        """From the fusion worker thread: keep only the newest and wake the sender."""
        self._count += 1
        self.latest = (self._count, cloud)
        self._loop.call_soon_threadsafe(self.fresh.set)

    async def send_loop(self) -> None:
        while True:
            await self.fresh.wait()
            self.fresh.clear()
            seq, cloud = self.latest  # set before `fresh` is (on_cloud)
            plan = self.link_budget.plan(min(len(cloud), self.budget))
            link = LinkThinning(plan.max_points, self._near_m, self._far_voxel_start_m)
            message, n = await asyncio.to_thread(cloud_message, cloud, self.budget, seq, self.highlight_changes(), link,
                                                 self.deflate)
            if self.pacing is not None:
                self.pacing.set(self.link_budget.pacing_bps())
            self.link_budget.send_started()
            await self.ws.send_bytes(message)
            self.link_budget.send_finished(len(message))
            self.link_budget.sent(n, None, len(message) if self.deflate else None)
            await asyncio.sleep(plan.period_s)  # what arrives meanwhile replaces `latest`

    async def receive_loop(self) -> None:
        while True:
            try:
                raw = parse_json(await receive_text(self.ws))
                self.budget = parse_budget(raw.get("max_points") if isinstance(raw, dict) else None)
            except ValueError as exc:  # BadFrame too
                await self.ws.send_text(json.dumps({"type": "error", "error": str(exc)}))


@router.websocket("/api/v1/live/points")
async def live_points(websocket: WebSocket) -> None:
    await websocket.accept()
    try:
        budget = parse_budget(websocket.query_params.get("max_points", str(DEFAULT_POINT_BUDGET)))
    except ValueError as exc:
        await websocket.send_text(json.dumps({"type": "error", "error": str(exc)}))
        await websocket.close(code=1008, reason=str(exc)[:120])
        return
    runtime = websocket.app.state.runtime
    link_budget = ViewBudget.of(runtime.config.viewer, BYTES_PER_POINT)
    on_loopback = is_loopback_client(websocket)
    if on_loopback:
        link_budget.lift_ceiling()  # a headset page on this machine: its link is memory
    client = _Client(websocket, budget, runtime.highlight_changes, link_budget, runtime.config.viewer.near_field_m,
                     runtime.far_voxel_start_m, deflate=not on_loopback)  # deflating for memory only costs time
    last = runtime.view_last()
    if last is not None:
        client.on_cloud(last)
    # Marked (new points known), as frames.last; with several robots every robot's, each tinted.
    unsubscribe = runtime.view_clouds.subscribe(client.on_cloud)
    tasks = [asyncio.create_task(client.send_loop()), asyncio.create_task(client.receive_loop())]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in done:
            if task.exception() is not None and not isinstance(task.exception(), (WebSocketDisconnect, RuntimeError)):
                log.error("live points websocket failed", exc_info=task.exception())
    finally:
        unsubscribe()
        for task in tasks:
            task.cancel()
