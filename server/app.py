"""The FastAPI app: control API, teleop websocket, the console page, the viser client.

The console (web/) is served at /, the viser web client (from the installed viser package) at
/viewer/ — same origin as the console, so the console can see keys pressed while the 3D view has
focus and tell a focus move into the view from the window losing focus. The viser client connects
by websocket to the viser server on `server.viser_port`.
"""

from __future__ import annotations

import contextlib
import pathlib

import viser
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from server.auth import AuthPolicy
from server.routes import api, recording, session, study, teleop_ws
from server.routes.render import make_render_router
from server.runtime import Runtime
from server.state import SharedState

WEB_DIR = pathlib.Path(__file__).resolve().parent.parent / "web"
VISER_CLIENT = pathlib.Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


def create_app(runtime: Runtime, auth: AuthPolicy, manage_runtime: bool = True) -> FastAPI:
    """The app around `runtime`; with `manage_runtime` the app's lifespan starts and closes it."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        if manage_runtime:
            runtime.start()
        try:
            yield
        finally:
            if manage_runtime:
                runtime.close()

    app = FastAPI(
        title="Reality Fusion control API",
        version="1",
        description="Drive a robot safely and watch its live camera fused into a 3DGS model of its facility.",
        lifespan=lifespan,
    )
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.state.runtime = runtime
    app.state.auth = auth
    app.state.shared_state = SharedState(runtime)
    app.include_router(api.router)
    app.include_router(teleop_ws.router)
    app.include_router(recording.router)
    app.include_router(study.router)
    app.include_router(session.router)
    app.include_router(make_render_router(runtime.render_inputs))

    @app.get("/", include_in_schema=False)
    def console() -> FileResponse:
        return FileResponse(WEB_DIR / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(WEB_DIR / "favicon.svg", media_type="image/svg+xml")

    @app.get("/viewer/", include_in_schema=False)
    def viewer_client() -> HTMLResponse:
        return HTMLResponse(VISER_CLIENT.read_text(), headers={"Cache-Control": "no-store"})

    @app.get("/api/v1/config/console", tags=["control"])
    def console_config(request: Request) -> dict:
        """What the console page needs to know: the viser port and whether driving needs a token."""
        return {
            "viser_port": runtime.viewer.port if runtime.viewer and runtime.viewer.server else None,
            "token_required": auth.required,
            "max_linear_mps": runtime.config.teleop.max_linear_mps,
            "max_angular_rps": runtime.config.teleop.max_angular_rps,
            "watchdog_s": runtime.config.teleop.watchdog_s,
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
