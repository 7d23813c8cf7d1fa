"""The WebXR page and what it loads (all GET; nothing here changes state):

    /xr/                    the page (web/xr/index.html)
    /xr/xr.js               its bundle (three.js + Spark + the page, built by `make setup`)
    /xr/teleop_worker.js    its teleop loop (a worker: the renderer cannot hold up driving)
    /api/v1/xr/config       follow-camera placement, caps, watchdog, whether driving needs a token
    /api/v1/robot/twin.json the Burger twin as triangle meshes (whole and cut in half), base frame
    /api/v1/scene.spz       the registered scene in the world frame as `.spz` v3, with an ETag (paced
                            beyond loopback; HEAD answers its headers alone)

Driving goes through the teleop websocket and the live points through `live_points`.
"""

from __future__ import annotations

import html
import pathlib

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse, Response, StreamingResponse

from rf.fusion.view_budget import ViewBudget
from rf.robot.burger_mesh import burger_meshes
from rf.robot.burger_model import BODY_CENTER_X_M
from server.pacing import paced_chunks
from server.page_policy import content_security_policy, inline_hashes
from server.routes.live_points import DEFAULT_POINT_BUDGET, MAX_POINT_BUDGET
from server.runtime import Runtime
from server.scene_spz import SceneSpzCache
from server.security import is_loopback_client

NO_STORE = {"Cache-Control": "no-store"}


def missing_bundle_page(bundle: pathlib.Path) -> str:
    """What /xr/ says, in the browser, when this install has no XR bundle (a build where npm never ran)."""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Reality Fusion — XR page not built</title>
<style>body {{ background: #0c0d10; color: #e8ecf2; font: 16px "DejaVu Sans", system-ui, sans-serif; margin: 2em; }}
code {{ background: #2a2f3a; padding: 1px 4px; border-radius: 3px; }}</style></head>
<body><h1>The headset page is not built</h1>
<p>This install has no XR bundle: <code>{html.escape(str(bundle))}</code> is missing, so the page
cannot load three.js and Spark. The console at <a href="/">/</a> works without it.</p>
<p>From a clone: <code>make setup</code>, or <code>npm ci &amp;&amp; npm run build</code> (Node.js &ge; 18 with npm),
then restart <code>rf serve</code>. Or install a wheel built where npm ran (the build refuses otherwise).</p>
</body></html>
"""


def etag_matches(if_none_match: str, etag: str) -> bool:
    """RFC 9110 §13.1.2: `If-None-Match` names the current representation when it is `*` or lists
    its entity tag under the weak comparison (a `W/` prefix on either side is ignored)."""
    if if_none_match.strip() == "*":
        return True
    bare = etag.removeprefix("W/")
    return any(t.strip().removeprefix("W/") == bare for t in if_none_match.split(",") if t.strip())


def make_xr_router(runtime: Runtime, web_dir: pathlib.Path) -> APIRouter:
    router = APIRouter(tags=["xr"])
    xr_dir = web_dir / "xr"
    bundle = xr_dir / "dist" / "xr.js"
    worker = xr_dir / "dist" / "teleop_worker.js"
    spz_cache = SceneSpzCache()

    @router.get("/xr/", include_in_schema=False)
    def xr_page() -> Response:
        if not bundle.is_file():  # the page would sit on "loading…" with a 503 only in devtools
            return HTMLResponse(missing_bundle_page(bundle), status_code=503, headers=NO_STORE)
        page = xr_dir / "index.html"
        # Framed by nobody. Spark sorts splats in WebAssembly ('wasm-unsafe-eval' compiles it, no
        # JavaScript eval) in workers it starts from blob: URLs; the page's own inline styles by hash.
        scripts, styles = inline_hashes(page.read_bytes())
        policy = content_security_policy(script_src=["'wasm-unsafe-eval'", *scripts], style_src=styles,
                                         worker_src=["'self'", "blob:"])
        return FileResponse(page, headers={**NO_STORE, "Content-Security-Policy": policy})

    @router.get("/xr/xr.js", include_in_schema=False)
    def xr_bundle() -> FileResponse:
        if not bundle.is_file():
            raise HTTPException(503, f"the XR page's bundle {bundle} is missing: run `make setup` (npm ci, then the esbuild step)")
        return FileResponse(bundle, media_type="text/javascript", headers={"Cache-Control": "no-cache"})

    @router.get("/xr/teleop_worker.js", include_in_schema=False)
    def xr_teleop_worker() -> FileResponse:
        if not worker.is_file():
            raise HTTPException(503, f"the XR page's teleop worker {worker} is missing: run `make setup` (npm ci, then the esbuild step)")
        return FileResponse(worker, media_type="text/javascript", headers={"Cache-Control": "no-cache"})

    @router.get("/api/v1/xr/config")
    def xr_config(request: Request) -> dict:
        """What the XR page needs besides the telemetry stream."""
        config = runtime.config
        follow = config.viewer.follow
        return {
            "token_required": request.app.state.auth.required,
            "max_linear_mps": config.teleop.max_linear_mps,
            "max_angular_rps": config.teleop.max_angular_rps,
            "watchdog_s": config.teleop.watchdog_s,
            "follow": {"back_m": follow.back_m, "up_m": follow.up_m},
            "scene": runtime.scene is not None,
            "point_budget": DEFAULT_POINT_BUDGET,
            "lod": config.xr.model_dump(),
            "max_point_budget": MAX_POINT_BUDGET,
        }

    twin_json: dict = {}

    @router.get("/api/v1/robot/twin.json")
    def twin() -> dict:
        """The Burger (`rf.robot.burger_model`) as meshes: `full`, and `cut` (x ≤ the body centre,
        for the egocentric view). Vertices are base-frame metres (x forward, z up), flat lists."""
        if not twin_json:
            camera_xyz_m = runtime.config.robot.camera_mount.xyz_m
            twin_json["full"] = [m.as_json() for m in burger_meshes(camera_xyz_m)]
            twin_json["cut"] = [m.as_json() for m in burger_meshes(camera_xyz_m, cut_x_m=BODY_CENTER_X_M)]
            twin_json["frame"] = "base_footprint"
        return twin_json

    spz_responses = {200: {"content": {"application/octet-stream": {}}}, 304: {}, 404: {}}

    # Two routes, not one api_route for both methods: OpenAPI needs an operation id each.
    @router.get("/api/v1/scene.spz", responses=spz_responses, operation_id="scene_spz")
    @router.head("/api/v1/scene.spz", responses=spz_responses, operation_id="scene_spz_headers")
    async def scene_spz(request: Request) -> Response:
        """The registered 3DGS scene in the world frame (REP-103, z up; `.spz` stores it as RUB)."""
        scene = runtime.scene
        if scene is None:
            raise HTTPException(404, "this server has no 3DGS scene (scene.enabled is false, or no scene.path "
                                     "and no simulated maze)")
        encoded = await run_in_threadpool(spz_cache.get, scene)
        headers = {"ETag": encoded.etag, "Cache-Control": "no-cache"}
        if etag_matches(request.headers.get("if-none-match", ""), encoded.etag):
            return Response(status_code=304, headers=headers)
        if request.method == "HEAD":  # what a GET would send, less the body
            return Response(status_code=200, media_type="application/octet-stream",
                            headers={**headers, "Content-Length": str(len(encoded.data))})
        if is_loopback_client(request):
            return Response(encoded.data, media_type="application/octet-stream", headers=headers)
        # Beyond loopback, at the view budget's pace: megabytes at once would fill a slow link's
        # queue ahead of the page's own drive commands (server.pacing).
        rate = ViewBudget.of(runtime.config.viewer).pacing_bps()
        return StreamingResponse(paced_chunks(encoded.data, rate), media_type="application/octet-stream",
                                 headers={**headers, "Content-Length": str(len(encoded.data))})

    return router
