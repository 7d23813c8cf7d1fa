"""The FastAPI app: control API, teleop websocket, the console page, the viser client.

The console (web/, shipped as the package `server.web`) is served at /, the viser web client (from the
installed viser package) at /viewer/, which the console frames from its other loopback name so
that the browser renders the view in a process of its own. The viser client's websocket goes
through `/viewer/ws` to viser on loopback (`server.routes.viewer_proxy`).

Every request, whatever its route, passes the browser guard first (`server.security`: Host,
Origin, JSON bodies), then the token gate where a token is set (`server.auth`); every response
gets its page policy (`server.page_policy`: who may frame it, what it may load). The API docs (/docs) are Swagger UI from the pinned npm package, bundled
into web/docs/dist/ by `make setup`: nothing loads from a CDN.
"""

from __future__ import annotations

import contextlib
import gc
import importlib.resources
import pathlib
import threading
from typing import Literal

import uvicorn
from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

from server.auth import COOKIE, AuthPolicy, TokenGateMiddleware
from server.models import ErrorBody, ValidationErrorBody
from server.pacing import PacedWebSocketsProtocol
from server.page_policy import PagePolicyMiddleware, content_security_policy, other_loopback_origin
from server.fleet import Fleet
from server.routes import api, foxglove_proxy, live_points, recording, robots, session, study, teleop_ws, viewer_proxy
from server.routes.render import RenderLimits, make_render_router
from server.routes.xr import make_xr_router
from server.runtime import Runtime
from server.security import BrowserGuard, BrowserGuardMiddleware
from server.state import SharedState
from server.ws_protocol import ServerWebSocketProtocol



def _web_dir() -> pathlib.Path:
    """The pages' folder: the repository's web/, installed as the package `server.web` (unzipped)."""
    root = importlib.resources.files("server.web")
    if not isinstance(root, pathlib.Path):  # a namespace: a stale server/web/ folder shadows web/
        raise RuntimeError(f"server.web is not one folder on the file system ({root!r}): "
                           "install the package unzipped, and remove a stale server/web/ left from before web/ moved")
    return root


WEB_DIR = _web_dir()


def uvicorn_config(runtime: Runtime | Fleet, auth: AuthPolicy, **kwargs) -> uvicorn.Config:
    """uvicorn's settings for this app (`kwargs`: where to listen, TLS, log level).

    No permessage-deflate, although browsers offer it: uvicorn compresses on the event loop, where
    the teleop socket's commands are handled too, and deflating one 23 MB scene message for a 3D
    view held the loop, and every command behind it, for up to a second (bench_remote_link: RTT
    p99 0.8-1.0 s while a 727k scene loaded, against 0.2-0.3 s without). The XR stream deflates
    its own messages in a worker thread (`rf.fusion.cloud_packet`). Websockets run
    `ServerWebSocketProtocol`: the routes can pace a view's connection (`server.pacing`), and a
    client that stops reading is cut off within `ws_ping_interval_s + ws_ping_timeout_s`."""
    server = (runtime.default if isinstance(runtime, Fleet) else runtime).config.server
    return uvicorn.Config(create_app(runtime, auth), ws_ping_interval=server.ws_ping_interval_s,
                          ws_ping_timeout=server.ws_ping_timeout_s, ws_per_message_deflate=False,
                          ws=ServerWebSocketProtocol, **kwargs)


# The cycle collector is the process's: apps running in it (two robots' servers, a test beside a
# server) share one freeze, handed back when the last of them closes.
_frozen_lock = threading.Lock()
_frozen_apps = 0


def _freeze_start_up() -> None:
    global _frozen_apps
    with _frozen_lock:
        gc.collect()
        gc.freeze()
        _frozen_apps += 1


def _unfreeze_at_close() -> None:
    global _frozen_apps
    with _frozen_lock:
        _frozen_apps -= 1
        if _frozen_apps == 0:
            gc.unfreeze()


def create_app(runtime: Runtime | Fleet, auth: AuthPolicy, manage_runtime: bool = True) -> FastAPI:
    """The app around `runtime` (one robot) or a fleet of them; with `manage_runtime` the app's
    lifespan starts and closes them. The single-robot routes drive the fleet's default robot."""
    fleet = runtime if isinstance(runtime, Fleet) else Fleet([runtime])
    runtime = fleet.default

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        if manage_runtime:
            fleet.start()
            # Hide what start-up made (torch, the scene, the maze: ~330k objects) from the cycle
            # collector: a full collection scanned them all in ~140 ms with the GIL held, and every
            # teleop ack in that window waited (the remote-link bench's steady RTT p99). Collected
            # first, so no garbage is frozen with them; objects made later are still collected;
            # closing (the last app's in the process) hands the frozen ones back.
            _freeze_start_up()
        try:
            yield
        finally:
            if manage_runtime:
                _unfreeze_at_close()
                fleet.close()

    app = FastAPI(
        title="Reality Fusion control API",
        version="1",
        description="Drive a robot safely and watch its live camera fused into a 3DGS model of its facility.",
        lifespan=lifespan,
        docs_url=None,  # served below from local assets, under the page policy
        redoc_url=None,
    )
    server_config = runtime.config.server
    app.add_middleware(TokenGateMiddleware, policy=auth, open_viewing=server_config.open_viewing)
    app.add_middleware(
        BrowserGuardMiddleware,
        guard=BrowserGuard.from_config(server_config.host, server_config.allowed_hosts, server_config.allowed_origins),
    )
    app.add_middleware(PagePolicyMiddleware)  # added last: outermost, so the guard's refusals get it too
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.state.runtime = runtime  # the default robot's
    app.state.fleet = fleet
    app.state.shared_states = {robot.name: SharedState(robot, fleet) for robot in fleet}
    app.state.auth = auth
    app.state.open_viewing = server_config.open_viewing
    app.state.shared_state = app.state.shared_states[runtime.name]
    # The error bodies every route really answers with (the 422 is `_validation_error`'s).
    errors = {
        400: {"model": ErrorBody, "description": "Host header not allowed (DNS rebinding guard)"},
        403: {"model": ErrorBody, "description": "Origin not allowed"},
        422: {"model": ValidationErrorBody, "description": "malformed request; nothing changed"},
    }
    app.include_router(api.router, responses=errors)
    app.include_router(robots.router, responses=errors)
    app.include_router(robots.per_robot, responses={**errors, **api.refusals(404)})
    app.include_router(teleop_ws.router)
    app.include_router(viewer_proxy.router)
    # Recording, replay and study refuse what the session is not doing (409) and need the token.
    session_refusals = {**errors, **api.refusals(401, 409, 415)}
    app.include_router(recording.router, responses=session_refusals)
    app.include_router(study.router, responses=session_refusals)
    app.include_router(session.router, responses=errors)
    limits = RenderLimits.from_config(server_config)
    robot_inputs = lambda name: fleet.robots[name].render_inputs if name in fleet.robots else None  # noqa: E731
    app.include_router(make_render_router(runtime.render_inputs, limits, robot_inputs), responses=errors)
    app.include_router(make_xr_router(runtime, WEB_DIR), responses=errors)
    app.include_router(live_points.router)
    app.include_router(foxglove_proxy.router)

    @app.get("/", include_in_schema=False)
    def console(request: Request, token: str | None = Query(None, max_length=256)) -> Response:
        """The console. `/?token=…` (the link printed at start-up) keeps a valid token in an
        HttpOnly, SameSite=Strict cookie and redirects to the bare URL, so it leaves the address bar."""
        if token is not None:
            response = RedirectResponse("/", status_code=303)
            if auth.check(token):
                response.set_cookie(COOKIE, token, httponly=True, samesite="strict", path="/",
                                    secure=request.url.scheme == "https")
            return response
        # Framed by nobody; it frames the 3D view from its other loopback name.
        view_origin = other_loopback_origin(request.url.scheme, request.url.hostname, request.url.port)
        policy = content_security_policy(frame_src=["'self'"] + ([view_origin] if view_origin else []))
        return FileResponse(WEB_DIR / "index.html",
                            headers={"Cache-Control": "no-store", "Content-Security-Policy": policy})

    docs_dir = WEB_DIR / "docs"

    @app.get("/docs", include_in_schema=False)
    def api_docs() -> FileResponse:
        """Swagger UI for /openapi.json (its script and styles: /docs/docs.js, /docs/docs.css)."""
        return FileResponse(docs_dir / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/docs/{name}", include_in_schema=False)
    def api_docs_asset(name: Literal["docs.js", "docs.css"]) -> FileResponse:
        asset = docs_dir / "dist" / name
        if not asset.is_file():
            raise HTTPException(503, f"the API docs' bundle {asset} is missing: run `make setup` (npm ci, then the esbuild step)")
        return FileResponse(asset, headers={"Cache-Control": "no-cache"})

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(WEB_DIR / "favicon.svg", media_type="image/svg+xml")

    @app.get("/api/v1/config/console", tags=["control"])
    def console_config(request: Request) -> dict:
        """What the console page needs to know: whether there is a 3D view, whether driving needs a
        token (and this browser has it in its cookie), the caps, and the mapping for non-standard
        gamepads."""
        return {
            "viewer": bool(runtime.viewer and runtime.viewer.server),
            "token_required": auth.required,
            "token_cookie": auth.required and auth.check(request.cookies.get(COOKIE)),
            "max_linear_mps": runtime.config.teleop.max_linear_mps,
            "max_angular_rps": runtime.config.teleop.max_angular_rps,
            "watchdog_s": runtime.config.teleop.watchdog_s,
            "gamepad": gamepad.model_dump() if (gamepad := runtime.config.viewer.gamepad) else None,
        }

    app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")
    return app


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """422 naming each bad field; the offending values are left out (NaN is not valid JSON)."""
    problems = [
        {"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()
    ]
    summary = "; ".join(f"{'.'.join(str(p) for p in e['loc'][1:]) or 'body'}: {e['msg']}" for e in problems)
    return JSONResponse({"detail": summary, "errors": problems}, status_code=422)
