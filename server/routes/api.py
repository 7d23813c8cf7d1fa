"""REST control API under /api/v1 (typed, OpenAPI at /docs)."""

from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Depends, HTTPException, Request, status

from rf.robot import CommandRejected, EStopLatched, LeaseError, LinkUnavailable
from server.auth import require_token
from server.goals import UnknownRoute
from server.models import (
    CameraModeRequest,
    CapsRequest,
    DriveRequest,
    EStopRequest,
    GoalEvent,
    GoalSelectRequest,
    GoalsResponse,
    LeaseAcquireRequest,
    LeaseReleaseRequest,
    LeaseResponse,
    Ok,
    State,
    ViewRequest,
)
from server.runtime import Runtime
from server.state import build_state

router = APIRouter(prefix="/api/v1", tags=["control"])
auth = [Depends(require_token)]


def runtime_of(request: Request) -> Runtime:
    return request.app.state.runtime


def http_error(exc: Exception) -> HTTPException:
    """The status code each refusal of the arbiter gets."""
    if isinstance(exc, CommandRejected):
        return HTTPException(422, str(exc))
    if isinstance(exc, (LeaseError, EStopLatched)):
        return HTTPException(status.HTTP_409_CONFLICT, str(exc))
    if isinstance(exc, LinkUnavailable):
        return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc))
    raise exc


@router.get("/state", response_model=State)
def get_state(request: Request) -> State:
    return build_state(runtime_of(request))


@router.post("/drive", response_model=Ok, dependencies=auth,
             responses={409: {"description": "lease or e-stop"}, 503: {"description": "link down"}})
def drive(body: DriveRequest, request: Request) -> Ok:
    """Drive at an absolute twist for `lifetime_s` (within the caps; beyond them: 422)."""
    try:
        runtime_of(request).arbiter.set_velocity(body.lease_id, body.linear_mps, body.angular_rps, body.lifetime_s)
    except (CommandRejected, LeaseError, EStopLatched, LinkUnavailable) as exc:
        raise http_error(exc) from None
    return Ok()


# Stop and e-stop run on asyncio's own executor, not the request thread pool that renders and
# other sync handlers can fill: stopping must not queue behind them.
@router.post("/stop", response_model=Ok)
async def stop(request: Request) -> Ok:
    """Zero velocity now (open to everyone: stopping is always safe)."""
    await asyncio.to_thread(runtime_of(request).arbiter.stop)
    return Ok()


@router.post(
    "/estop",
    response_model=Ok,
    openapi_extra={"requestBody": {"required": False, "content": {
        "application/json": {"schema": EStopRequest.model_json_schema()}}}},
)
async def estop(request: Request) -> Ok:
    """Latch the e-stop (open to everyone, token or not).

    The body (`{"reason": "..."}`) is optional and never refused: whatever arrives, or nothing,
    the e-stop latches; an unreadable reason becomes "operator".
    """
    await asyncio.to_thread(runtime_of(request).arbiter.estop, await _estop_reason(request))
    return Ok(detail="e-stop latched")


async def _estop_reason(request: Request) -> str:
    try:
        reason = json.loads(await request.body()).get("reason")
    except Exception:  # any body at all must still latch the e-stop
        return "operator"
    return str(reason)[:200] if reason else "operator"


@router.post("/estop/reset", response_model=Ok, dependencies=auth)
def estop_reset(request: Request) -> Ok:
    runtime_of(request).arbiter.reset_estop()
    return Ok(detail="e-stop reset")


@router.post("/localise/reset", response_model=Ok, dependencies=auth)
def localise_reset(request: Request) -> Ok:
    """Put the map → odom correction back to the configured start pose."""
    runtime_of(request).localiser.reset()
    return Ok(detail="localisation reset to the start pose")


@router.post("/lease/acquire", response_model=LeaseResponse, dependencies=auth,
             responses={409: {"description": "held by another client"}})
def lease_acquire(request: Request, body: LeaseAcquireRequest | None = None) -> LeaseResponse:
    arbiter = runtime_of(request).arbiter
    try:
        lease = arbiter.acquire_lease(body.holder if body else "operator")
    except LeaseError as exc:
        raise http_error(exc) from None
    return LeaseResponse(lease_id=lease.lease_id, holder=lease.holder, timeout_s=arbiter.config.lease_timeout_s)


@router.post("/lease/release", response_model=Ok, dependencies=auth)
def lease_release(body: LeaseReleaseRequest, request: Request) -> Ok:
    if not runtime_of(request).arbiter.release_lease(body.lease_id):
        raise HTTPException(status.HTTP_409_CONFLICT, "this lease id does not hold the drive lease")
    return Ok(detail="lease released; robot stopped")


@router.put("/teleop/caps", response_model=Ok, dependencies=auth)
def set_caps(body: CapsRequest, request: Request) -> Ok:
    """Lower (or restore) the speed caps; never above the configured ones (422)."""
    try:
        runtime_of(request).arbiter.set_caps(body.max_linear_mps, body.max_angular_rps)
    except CommandRejected as exc:
        raise http_error(exc) from None
    return Ok()


def _viewer(request: Request):
    viewer = runtime_of(request).viewer
    if viewer is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "this server runs without the 3D view")
    return viewer


@router.put("/camera", response_model=Ok)
def set_camera(body: CameraModeRequest, request: Request) -> Ok:
    """Follow or free camera for one view: by viser `client_id` or by the console page's tag."""
    viewer = _viewer(request)
    if (body.client_id is None) == (body.console_tag is None):
        raise HTTPException(422, "give exactly one of client_id and console_tag")
    ids = [body.client_id] if body.client_id is not None else viewer.client_ids_for_tag(body.console_tag)
    if not ids or any(cid not in viewer.clients() for cid in ids):
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no connected 3D view matches")
    for cid in ids:
        viewer.set_camera_mode(cid, body.mode)
    return Ok(detail=f"{body.mode} camera for {len(ids)} view(s)")


@router.put("/view", response_model=Ok, dependencies=auth)
def set_view(body: ViewRequest, request: Request) -> Ok:
    """Layer visibility and live point size, shared by every view."""
    viewer = _viewer(request)
    for name, visible in body.layers.items():
        viewer.set_layer(name, visible)
    if body.point_size_m is not None:
        viewer.set_point_size(body.point_size_m)
    return Ok()


def _goals_response(runtime: Runtime) -> GoalsResponse:
    s = runtime.goals.status()
    return GoalsResponse(
        routes=s.routes, active_route=s.active_route, next_index=s.next_index, reached=s.reached,
        started_s=s.started_s, finished_s=s.finished_s,
        events=[GoalEvent.of(e) for e in s.events],
    )


@router.get("/goals", response_model=GoalsResponse)
def get_goals(request: Request) -> GoalsResponse:
    return _goals_response(runtime_of(request))


@router.post("/goals", response_model=GoalsResponse, dependencies=auth)
def select_goals(body: GoalSelectRequest, request: Request) -> GoalsResponse:
    runtime = runtime_of(request)
    try:
        runtime.goals.select(body.route)
    except UnknownRoute as exc:
        raise HTTPException(422, exc.args[0]) from None
    select_route = getattr(runtime.link, "select_route", None)  # the simulator times the study's task
    if select_route is not None and body.route is not None:
        select_route(body.route)
    return _goals_response(runtime)
