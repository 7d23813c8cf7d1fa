"""`GET /api/v1/render`: a headless image of the scene, live points and twin from any camera.

    view=follow                          the robot's follow camera (needs a robot pose)
    view=pose&x=&y=&z=&qw=&qx=&qy=&qz=   camera at (x, y, z) world metres, camera-to-world
                                         quaternion in the OpenCV optical convention
    view=look_at&eye_x=..&target_z=      camera at eye looking at target, world +z up
    width, height (16..4096 px), fov_deg (vertical), format=png|jpeg, quality (JPEG 1..100)
    layers=splats,live,twin,goals        what to draw (default: what the 3D view shows); the follow
                                         view cuts the twin in half as the 3D view's follow mode does

Bad sizes and malformed poses are 422 with a message; a follow view before any odometry is 409.
Rendering runs in the thread pool under one lock: on a small CPU two concurrent renders only
slow each other down, and the renderer's tensors are shared.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Callable, Literal

from fastapi import APIRouter, HTTPException, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from rf.render.cameras import RenderCamera
from rf.render.errors import RenderError
from rf.render.view import RENDER_LAYERS, RenderInputs, encode, render_view
from server.viewer.twin import BODY_CENTER_X_M

MIN_SIDE_PX = 16
MAX_SIDE_PX = 4096
MEDIA_TYPES = {"png": "image/png", "jpeg": "image/jpeg"}


def _need(name: str, value: float | None) -> float:
    if value is None:
        raise HTTPException(422, f"parameter {name} is required for this view")
    if not math.isfinite(value):
        raise HTTPException(422, f"parameter {name} must be finite, got {value}")
    return value


def make_render_router(get_render_inputs: Callable[[], RenderInputs]) -> APIRouter:
    """The render route; `get_render_inputs` returns the latest scene/cloud/pose (no copies)."""
    router = APIRouter(tags=["render"])
    lock = threading.Lock()

    def render_sync(view: str, pose: tuple[float, ...], width: int, height: int, fov_deg: float | None, fmt: str,
                    quality: int, layers: frozenset[str] | None) -> bytes:  # fmt: skip
        # In the thread pool: the first call may build the server's Renderer (tensors, covariances).
        inputs = get_render_inputs()
        inputs = dataclasses.replace(
            inputs, layers=inputs.layers if layers is None else layers,
            twin_cut_x_m=BODY_CENTER_X_M if view == "follow" else None,  # as the 3D view's follow mode
        )
        fov = fov_deg if fov_deg is not None else inputs.follow.vertical_fov_deg
        intrinsics = RenderCamera.intrinsics_from_fov(width, height, fov)
        if view == "follow":
            if inputs.T_world_base is None:
                raise HTTPException(409, "the follow view needs a robot pose and none has arrived yet")
            camera = RenderCamera.follow(inputs.T_world_base, intrinsics, inputs.follow)
        elif view == "pose":
            camera = RenderCamera.from_xyz_wxyz(pose[:3], pose[3:], intrinsics)
        else:
            camera = RenderCamera.look_at(pose[:3], pose[3:], intrinsics)
        with lock:
            return encode(render_view(inputs, camera), fmt, quality)  # type: ignore[arg-type]

    @router.get("/api/v1/render", response_class=Response, responses={200: {"content": {m: {} for m in MEDIA_TYPES.values()}}})
    async def render(
        view: Literal["follow", "pose", "look_at"] = "follow",
        width: int = Query(640, ge=MIN_SIDE_PX, le=MAX_SIDE_PX),
        height: int = Query(480, ge=MIN_SIDE_PX, le=MAX_SIDE_PX),
        fov_deg: float | None = Query(None, gt=1.0, lt=179.0, description="vertical field of view; follow's own by default"),  # bounds refuse nan/inf
        format: Literal["png", "jpeg"] = "png",
        quality: int = Query(90, ge=1, le=100),
        x: float | None = None,
        y: float | None = None,
        z: float | None = None,
        qw: float | None = None,
        qx: float | None = None,
        qy: float | None = None,
        qz: float | None = None,
        eye_x: float | None = None,
        eye_y: float | None = None,
        eye_z: float | None = None,
        target_x: float | None = None,
        target_y: float | None = None,
        target_z: float | None = None,
        layers: str | None = Query(None, description=f"comma-separated, of {','.join(RENDER_LAYERS)} (empty: none); "
                                   "default: the layers the 3D view shows"),  # fmt: skip
    ) -> Response:
        chosen = None
        if layers is not None:
            chosen = frozenset(filter(None, (name.strip() for name in layers.split(","))))
            if chosen - set(RENDER_LAYERS):
                raise HTTPException(422, f"unknown layer(s) {sorted(chosen - set(RENDER_LAYERS))}; layers: {list(RENDER_LAYERS)}")
        if view == "pose":
            names = ("x", "y", "z", "qw", "qx", "qy", "qz")
            pose = tuple(_need(n, v) for n, v in zip(names, (x, y, z, qw, qx, qy, qz)))
        elif view == "look_at":
            names = ("eye_x", "eye_y", "eye_z", "target_x", "target_y", "target_z")
            pose = tuple(_need(n, v) for n, v in zip(names, (eye_x, eye_y, eye_z, target_x, target_y, target_z)))
        else:
            pose = ()
        started = time.perf_counter()
        try:
            body = await run_in_threadpool(render_sync, view, pose, width, height, fov_deg, format, quality, chosen)
        except RenderError as exc:
            raise HTTPException(422, str(exc)) from None
        elapsed_ms = (time.perf_counter() - started) * 1000.0
        return Response(
            content=body,
            media_type=MEDIA_TYPES[format],
            headers={"Cache-Control": "no-store", "X-Render-Ms": f"{elapsed_ms:.1f}"},
        )

    return router
