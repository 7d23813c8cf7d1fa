"""`GET /api/v1/render`: a headless image of the scene, live points and twin from any camera.

    view=follow                          the robot's follow camera (needs a robot pose)
    view=pose&x=&y=&z=&qw=&qx=&qy=&qz=   camera at (x, y, z) world metres, camera-to-world
                                         quaternion in the OpenCV optical convention
    view=look_at&eye_x=..&target_z=      camera at eye looking at target, world +z up
    width, height (16..4096 px, width × height within the pixel budget), fov_deg (vertical),
    format=png|jpeg, quality (JPEG 1..100)
    layers=splats,live,twin,goals        what to draw (default: what the 3D view shows); the follow
                                         view cuts the twin in half as the 3D view's follow mode does
    robot=NAME                           several robots: whose follow camera (and whose twin it cuts;
                                         default: the default robot's); every robot's twin, in its
                                         colour, and live points are drawn

Bad sizes and malformed poses are 422 with a message; a follow view before any odometry is 409.
Rendering is bounded so that the route is no CPU or memory sink: a pixel budget
(`RenderLimits.max_pixels`), at most `max_concurrent` renders in flight (one more is 429 with
`Retry-After`), and a timeout (503; the render still finishes in its thread and holds its slot
until then, so the work in flight stays bounded). Renders run one at a time under a lock: on a
small CPU two concurrent renders only slow each other down, and the renderer's tensors are shared.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import functools
import threading
import time
from typing import Callable, Literal

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response

from rf.config import ServerConfig
from rf.render.cameras import RenderCamera
from rf.render.errors import RenderError
from rf.render.view import RENDER_LAYERS, RenderInputs, encode, render_view
from server.models import ErrorBody
from rf.robot.burger_model import BODY_CENTER_X_M

MIN_SIDE_PX = 16
MAX_SIDE_PX = 4096
MAX_COORDINATE_M = 1e4  # a camera 10 km from the world origin is a typo (and ±1e308 overflows)
MAX_QUATERNION_COMPONENT = 1e6  # any non-zero norm is accepted, within what squares without overflow
MEDIA_TYPES = {"png": "image/png", "jpeg": "image/jpeg"}


@dataclasses.dataclass(frozen=True)
class RenderLimits:
    max_pixels: int
    max_concurrent: int
    timeout_s: float

    @classmethod
    def from_config(cls, server: ServerConfig = ServerConfig()) -> "RenderLimits":
        """`server.render_*` (the config's defaults when none is given)."""
        return cls(server.render_max_pixels, server.render_max_concurrent, server.render_timeout_s)


def _coordinate(description: str):
    return Query(None, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M, allow_inf_nan=False, description=description)


def _quaternion(description: str):
    return Query(None, ge=-MAX_QUATERNION_COMPONENT, le=MAX_QUATERNION_COMPONENT, allow_inf_nan=False,
                 description=description)


def _need(name: str, value: float | None) -> float:
    if value is None:
        raise HTTPException(422, f"parameter {name} is required for this view")
    return value  # finite and bounded: the Query bounds refuse NaN, infinities and overflowing values


def make_render_router(get_render_inputs: Callable[[], RenderInputs],
                       limits: RenderLimits = RenderLimits.from_config(),
                       robot_inputs: Callable[[str], Callable[[], RenderInputs] | None] | None = None) -> APIRouter:
    """The render route; `get_render_inputs` returns the latest scene/cloud/pose (no copies);
    `robot_inputs(name)` the same for a fleet's robot by name (None: no such robot, 404)."""
    router = APIRouter(tags=["render"])
    lock = threading.Lock()
    slots = threading.BoundedSemaphore(limits.max_concurrent)  # released by the render thread itself
    # Its own workers, not the event loop's pool: those are daemon threads, and a render still in
    # torch when the interpreter exits (a timed-out one, or Ctrl-C mid-render) aborted the process
    # ("terminate called without an active exception", exit 134). These are joined at exit, each
    # after its one bounded render.
    workers = concurrent.futures.ThreadPoolExecutor(limits.max_concurrent, thread_name_prefix="render")

    def render_in_slot(progress: dict, *args) -> bytes:
        try:
            return render_sync(progress, *args)
        finally:
            slots.release()

    def render_sync(progress: dict, view: str, pose: tuple[float, ...], width: int, height: int, fov_deg: float | None,
                    fmt: str, quality: int, layers: frozenset[str] | None,
                    inputs_of: Callable[[], RenderInputs] = get_render_inputs) -> bytes:  # fmt: skip
        # In the thread pool: the first call may build the server's Renderer (tensors, covariances).
        # `progress` says how far it got, for the timeout's message.
        progress["stage"] = "preparing the renderer"
        inputs = inputs_of()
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
        progress["stage"] = "waiting for the render before it (renders run one at a time)"
        with lock:
            renderer = inputs.renderer
            progress["stage"] = (f"drawing {renderer.count if renderer else 0} Gaussians at {width}x{height} on "
                                 + ("the CPU (torch sees no CUDA GPU)" if renderer is None or renderer.device.type == "cpu"
                                    else str(renderer.device)))  # fmt: skip
            return encode(render_view(inputs, camera), fmt, quality)  # type: ignore[arg-type]

    busy = {"model": ErrorBody, "description": "too many renders in flight (see Retry-After)"}
    responses = {200: {"content": {m: {} for m in MEDIA_TYPES.values()}},
                 409: {"model": ErrorBody, "description": "follow view before any robot pose"},
                 429: busy, 503: {"model": ErrorBody, "description": "the render timed out"}}

    @router.get("/api/v1/render", response_class=Response, responses=responses)
    async def render(
        view: Literal["follow", "pose", "look_at"] = "follow",
        width: int = Query(640, ge=MIN_SIDE_PX, le=MAX_SIDE_PX),
        height: int = Query(480, ge=MIN_SIDE_PX, le=MAX_SIDE_PX),
        fov_deg: float | None = Query(None, gt=1.0, lt=179.0, description="vertical field of view; follow's own by default"),  # bounds refuse nan/inf
        format: Literal["png", "jpeg"] = "png",
        quality: int = Query(90, ge=1, le=100),
        x: float | None = _coordinate("camera position, world m"),
        y: float | None = _coordinate("camera position, world m"),
        z: float | None = _coordinate("camera position, world m"),
        qw: float | None = _quaternion("camera-to-world quaternion (optical axes), any non-zero norm"),
        qx: float | None = _quaternion("camera-to-world quaternion"),
        qy: float | None = _quaternion("camera-to-world quaternion"),
        qz: float | None = _quaternion("camera-to-world quaternion"),
        eye_x: float | None = _coordinate("look-at eye, world m"),
        eye_y: float | None = _coordinate("look-at eye, world m"),
        eye_z: float | None = _coordinate("look-at eye, world m"),
        target_x: float | None = _coordinate("look-at target, world m"),
        target_y: float | None = _coordinate("look-at target, world m"),
        target_z: float | None = _coordinate("look-at target, world m"),
        layers: str | None = Query(None, description=f"comma-separated, of {','.join(RENDER_LAYERS)} (empty: none); "
                                   "default: the layers the 3D view shows"),  # fmt: skip
        robot: str | None = Query(None, max_length=32, description="whose follow camera (GET /api/v1/robots); "
                                  "default: the default robot's"),
    ) -> Response:
        if width * height > limits.max_pixels:
            raise HTTPException(422, f"{width}×{height} is {width * height} pixels, beyond this server's budget of "
                                     f"{limits.max_pixels} (server.render_max_pixels)")
        chosen = None
        if layers is not None:
            chosen = frozenset(filter(None, (name.strip() for name in layers.split(","))))
            if chosen - set(RENDER_LAYERS):
                raise HTTPException(422, f"unknown layer(s) {sorted(chosen - set(RENDER_LAYERS))}; layers: {list(RENDER_LAYERS)}")
        inputs_of = get_render_inputs
        if robot is not None:
            inputs_of = robot_inputs(robot) if robot_inputs is not None else None
            if inputs_of is None:
                raise HTTPException(404, f"no robot named {robot!r} is served here")
        if view == "pose":
            names = ("x", "y", "z", "qw", "qx", "qy", "qz")
            pose = tuple(_need(n, v) for n, v in zip(names, (x, y, z, qw, qx, qy, qz)))
        elif view == "look_at":
            names = ("eye_x", "eye_y", "eye_z", "target_x", "target_y", "target_z")
            pose = tuple(_need(n, v) for n, v in zip(names, (eye_x, eye_y, eye_z, target_x, target_y, target_z)))
        else:
            pose = ()
        if not slots.acquire(blocking=False):
            raise HTTPException(429, f"{limits.max_concurrent} renders are in flight already; try again shortly",
                                headers={"Retry-After": "1"})
        started = time.perf_counter()
        progress: dict = {"stage": "waiting for a worker thread"}
        job = asyncio.get_running_loop().run_in_executor(workers, functools.partial(
            render_in_slot, progress, view, pose, width, height, fov_deg, format, quality, chosen, inputs_of))
        try:
            body = await asyncio.wait_for(asyncio.shield(job), timeout=limits.timeout_s)
        except TimeoutError:
            job.add_done_callback(lambda t: t.cancelled() or t.exception())  # collected: no "never retrieved"
            raise HTTPException(503, f"the render took longer than {limits.timeout_s:g} s (server.render_timeout_s); it was "
                                     f"still {progress['stage']}: ask for a smaller width x height or fewer layers, or "
                                     "raise server.render_timeout_s on a slow machine", headers={"Retry-After": "5"}) from None
        except RenderError as exc:
            raise HTTPException(422, str(exc)) from None
        elapsed_ms = (time.perf_counter() - started) * 1000.0
        return Response(
            content=body,
            media_type=MEDIA_TYPES[format],
            headers={"Cache-Control": "no-store", "X-Render-Ms": f"{elapsed_ms:.1f}"},
        )

    return router
