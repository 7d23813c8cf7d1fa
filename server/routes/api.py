"""REST control API under /api/v1 (typed, OpenAPI at /docs).

The routes of one robot (`robot_router`: state, drive, stop, e-stop, lease, caps, goals, the
localiser's reset) are served twice: under /api/v1 for the default robot, and under
/api/v1/robots/{robot} for any robot of the fleet (`server.routes.robots`); `runtime_of` gives
each call its robot's runtime."""

from __future__ import annotations

import asyncio
import dataclasses
import json

from fastapi import APIRouter, Depends, HTTPException, Request, status

from rf.robot import CommandRejected, EStopLatched, LeaseError, LinkUnavailable, NotRearmed
from server.audit import client_of, record
from server.auth import require_token
from server.goals import UnknownRoute
from server.models import (
    CameraModeRequest,
    CapsRequest,
    ConsoleTag,
    DriveRequest,
    EStopRequest,
    EStopResetRequest,
    ErrorBody,
    GoalEvent,
    GoalSelectRequest,
    GoalsResponse,
    LeaseAcquireRequest,
    LeaseReleaseRequest,
    LeaseResponse,
    Ok,
    SplatDetailRequest,
    State,
    StreamBudgetRequest,
    StreamReport,
    StreamResponse,
    ViewRequest,
    XrModeRequest,
)
from server.runtime import Runtime
from server.state import build_state
from server.study import StudyLocked

router = APIRouter(prefix="/api/v1", tags=["control"])
robot_router = APIRouter(tags=["control"])  # one robot's routes, without their prefix
auth = [Depends(require_token)]
_REFUSALS = {
    401: "a valid token is required",
    404: "no such view",
    409: "the lease is held by another client, or the e-stop is latched, or a study trial's condition "
         "locks this setting (the detail says which)",
    415: "the body is not JSON (Content-Type: application/json)",
    503: "the robot link or the 3D view is not available",
}


def refusals(*codes: int) -> dict:
    """OpenAPI entries for the refusals a route answers with (all `ErrorBody`)."""
    return {code: {"model": ErrorBody, "description": _REFUSALS[code]} for code in codes}


def refusal(code: int, description: str) -> dict:
    """The OpenAPI entry of one route's own refusal, where the shared description does not fit."""
    return {code: {"model": ErrorBody, "description": description}}


def runtime_of(request: Request) -> Runtime:
    """The runtime of the robot the path names (/api/v1/robots/{robot}/...), else the default robot's."""
    name = request.path_params.get("robot")
    return request.app.state.runtime if name is None else runtime_of_name(request, name)


def runtime_of_name(request: Request, name: str) -> Runtime:
    """The fleet's robot `name`; 404 naming the served robots for another name."""
    try:
        return request.app.state.fleet.get(name)
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


def refuse_during_trial(request: Request, what: str) -> None:
    """409 with the reason while a study trial's condition holds (the attempt is logged as an
    event, so the trial's recording has it)."""
    study = runtime_of(request).study
    if study is None:
        return
    try:
        study.refuse_if_locked(what, client_of(request))
    except StudyLocked as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None


def http_error(exc: Exception) -> HTTPException:
    """The status code each refusal of the arbiter gets."""
    if isinstance(exc, CommandRejected):
        return HTTPException(422, str(exc))
    if isinstance(exc, (LeaseError, EStopLatched, NotRearmed)):
        return HTTPException(status.HTTP_409_CONFLICT, str(exc))
    if isinstance(exc, LinkUnavailable):
        return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc))
    raise exc


@robot_router.get("/state", response_model=State)
def get_state(request: Request) -> State:
    return build_state(runtime_of(request))


@robot_router.post("/drive", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415, 503))
def drive(body: DriveRequest, request: Request) -> Ok:
    """Drive at an absolute twist for `lifetime_s` (within the caps; beyond them: 422)."""
    arbiter = runtime_of(request).arbiter
    twist = dict(linear_mps=body.linear_mps, angular_rps=body.angular_rps, lifetime_s=body.lifetime_s)
    try:
        arbiter.set_velocity(body.lease_id, body.linear_mps, body.angular_rps, body.lifetime_s)
    except (CommandRejected, LeaseError, EStopLatched, LinkUnavailable) as exc:
        record(request, "drive", arbiter.lease_holder, f"refused: {exc}", **twist)
        raise http_error(exc) from None
    record(request, "drive", arbiter.lease_holder, **twist)
    return Ok()


# Stop and e-stop run on asyncio's own executor, not the request thread pool that renders and
# other sync handlers can fill: stopping must not queue behind them.
@robot_router.post("/stop", response_model=Ok)
async def stop(request: Request) -> Ok:
    """Zero velocity now (open to everyone: stopping is always safe)."""
    await asyncio.to_thread(runtime_of(request).arbiter.stop)
    record(request, "stop", runtime_of(request).arbiter.lease_holder)
    return Ok()


@robot_router.post(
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
    reason, lease_id = await _estop_body(request)
    arbiter = runtime_of(request).arbiter
    by_driver = lease_id is not None and arbiter.holds_lease(lease_id)
    await asyncio.to_thread(arbiter.estop, reason, f"rest {client_of(request)}", by_driver)
    # Credited to whoever sent it, not to the lease holder (a REST caller proves to be the driver
    # only by presenting the lease_id).
    record(request, "estop", None, reason=reason, lease_holder=arbiter.lease_holder, by_driver=by_driver)
    return Ok(detail="e-stop latched")


async def _estop_body(request: Request) -> tuple[str, str | None]:
    """(reason, lease_id) of an e-stop body; anything unreadable: ("operator", None)."""
    try:
        body = json.loads(await request.body())
        reason, lease_id = body.get("reason"), body.get("lease_id")
    except Exception:  # any body at all must still latch the e-stop
        return "operator", None
    return (str(reason)[:200] if reason else "operator"), (lease_id if isinstance(lease_id, str) else None)


@robot_router.post("/estop/reset", response_model=Ok, dependencies=auth, responses={
    **refusals(401, 415), **refusal(409, "a lease is held and this call did not present its lease_id")})
def estop_reset(request: Request, body: EStopResetRequest | None = None) -> Ok:
    """Unlatch the e-stop: the driver's act. While a lease is held, only a call presenting its
    `lease_id` (from `lease/acquire`) may (409 otherwise). Nothing moves afterwards until the
    driver sends a fresh command (joystick drivers: let go of the deadman and press it again)."""
    arbiter = runtime_of(request).arbiter
    lease_id = body.lease_id if body else None
    holder = arbiter.lease_holder
    try:
        was_latched = arbiter.reset_estop(lease_id, f"rest {client_of(request)}")
    except LeaseError as exc:
        record(request, "estop.reset", None, f"refused: {exc}")
        raise HTTPException(status.HTTP_409_CONFLICT, f"{exc}: only the driver may reset the e-stop "
                                                      "(send the lease_id from lease/acquire)") from None
    # Credited to the caller: a lease holder's label only when one was held, so the caller proved to be it.
    record(request, "estop.reset", holder)
    return Ok(detail="e-stop reset; nothing moves until a fresh command" if was_latched else "e-stop was not latched")


@robot_router.post("/localise/reset", response_model=Ok, dependencies=auth, responses=refusals(401, 415))
def localise_reset(request: Request) -> Ok:
    """Put the map → odom correction back to the configured start pose."""
    runtime_of(request).localiser.reset()
    return Ok(detail="localisation reset to the start pose")


@robot_router.post("/lease/acquire", response_model=LeaseResponse, dependencies=auth, responses=refusals(401, 409, 415))
def lease_acquire(request: Request, body: LeaseAcquireRequest | None = None) -> LeaseResponse:
    arbiter = runtime_of(request).arbiter
    holder = body.holder if body else "operator"
    try:
        lease = arbiter.acquire_lease(holder)
    except LeaseError as exc:
        record(request, "lease.acquire", holder, f"refused: {exc}")
        raise http_error(exc) from None
    record(request, "lease.acquire", holder)
    return LeaseResponse(lease_id=lease.lease_id, holder=lease.holder, timeout_s=arbiter.config.lease_timeout_s)


@robot_router.post("/lease/release", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415))
def lease_release(body: LeaseReleaseRequest, request: Request) -> Ok:
    arbiter = runtime_of(request).arbiter
    holder = arbiter.lease_holder
    if not arbiter.release_lease(body.lease_id):
        record(request, "lease.release", holder, "refused: not the holder's lease id")
        raise HTTPException(status.HTTP_409_CONFLICT, "this lease id does not hold the drive lease")
    record(request, "lease.release", holder)
    return Ok(detail="lease released; robot stopped")


@robot_router.put("/teleop/caps", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415))
def set_caps(body: CapsRequest, request: Request) -> Ok:
    """Lower (or restore) the speed caps; never above the configured ones (422); not during a
    study trial (409: its condition sets them)."""
    arbiter = runtime_of(request).arbiter
    refuse_during_trial(request, "a speed-cap change")
    caps = dict(max_linear_mps=body.max_linear_mps, max_angular_rps=body.max_angular_rps)
    try:
        arbiter.set_caps(body.max_linear_mps, body.max_angular_rps)
    except CommandRejected as exc:
        record(request, "caps", arbiter.lease_holder, f"refused: {exc}", **caps)
        raise http_error(exc) from None
    record(request, "caps", arbiter.lease_holder, **caps)
    return Ok()


def _viewer(request: Request):
    viewer = runtime_of(request).viewer
    if viewer is None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "this server runs without the 3D view")
    return viewer


def refuse_camera_change(request: Request, mode: str, surface: str) -> None:
    """409 when a study condition locks the camera to another mode (logged as an event)."""
    study = runtime_of(request).study
    lock = study.camera_lock if study is not None else None
    if lock is not None and mode != lock:
        refuse_during_trial(request, f"{surface} switch to {mode} (locked to {lock})")


@router.put("/camera", response_model=Ok, dependencies=auth, responses={
    **refusals(401, 404, 415, 503), **refusal(409, "the study's condition locks the camera to the other mode")})
def set_camera(body: CameraModeRequest, request: Request) -> Ok:
    """Follow or free camera for the views of one console page, named by the random tag that page
    gave them (viser's own client ids count up from 0, so anyone could guess them). While a study
    condition locks the camera, another mode is refused (409)."""
    viewer = _viewer(request)
    refuse_camera_change(request, body.mode, "a camera")
    if body.robot is not None:
        runtime_of_name(request, body.robot)  # 404 for a robot not served
    follow = None if body.robot == request.app.state.fleet.default.name else body.robot
    ids = _views_of(viewer, body.console_tag)
    for cid in ids:
        try:
            viewer.set_camera_mode(cid, body.mode, follow)
        except KeyError:  # that view disconnected meanwhile
            pass
    return Ok(detail=f"{body.mode} camera for {len(ids)} view(s)")


@router.put("/view", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415, 503))
def set_view(body: ViewRequest, request: Request) -> Ok:
    """Layer visibility and live point size, shared by every view. During a study trial its
    condition says every layer: a layer that differs from it is refused (409)."""
    viewer = _viewer(request)
    shown = viewer.layers
    changed = {name: on for name, on in body.layers.items() if shown.get(name) != on}
    if changed:
        refuse_during_trial(request, f"a layer change {changed}")
    viewer.update_view(body.layers, body.point_size_m)
    return Ok()


@router.put("/xr/mode", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415), tags=["xr"])
def set_xr_mode(body: XrModeRequest, request: Request) -> Ok:
    """The XR page's egocentric (follow) / exocentric (free) switch: 200, or 409 with the reason
    while a study condition locks the camera to the other mode (the attempt is logged)."""
    refuse_camera_change(request, body.mode, "an XR mode")
    return Ok(detail=f"{body.mode} view")


def _views_of(viewer, console_tag: str) -> list[int]:
    ids = viewer.client_ids_for_tag(console_tag)
    if not ids:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no connected 3D view has this console tag")
    return ids


@router.get("/view/stream", response_model=StreamResponse, responses=refusals(503))
def get_stream(console_tag: ConsoleTag, request: Request) -> StreamResponse:
    """The live cloud's budget, rate and points per frame as delivered to one console's 3D views
    (none yet while its view is still connecting), and how much of the scene each has."""
    viewer = _viewer(request)
    reports = viewer.budget_reports(viewer.client_ids_for_tag(console_tag))
    views = []
    for client_id, report in reports.items():
        have, total = viewer.scene_progress(client_id)
        views.append(StreamReport(**dataclasses.asdict(report), scene_gaussians=have, scene_total_gaussians=total,
                                  splat_detail=viewer.splat_detail(client_id)))
    return StreamResponse(views=views)


@router.put("/view/stream", response_model=Ok, dependencies=auth, responses=refusals(401, 404, 415, 503))
def set_stream(body: StreamBudgetRequest, request: Request) -> Ok:
    """One console's own ceiling for its live view (the quality slider); null restores the configured one."""
    viewer = _viewer(request)
    viewer.set_budget_override(_views_of(viewer, body.console_tag), body.max_mbps)
    return Ok()


@router.put("/view/splats", response_model=Ok, dependencies=auth, responses=refusals(401, 404, 415, 503))
def set_splats(body: SplatDetailRequest, request: Request) -> Ok:
    """One console's 3D view shows the whole scene or only its preview (the console's "whole scene"
    box: off on a slow link, so the view is never sent the whole scene)."""
    viewer = _viewer(request)
    viewer.set_splat_detail(_views_of(viewer, body.console_tag), body.detail)
    return Ok()


def _goals_response(runtime: Runtime) -> GoalsResponse:
    s = runtime.goals.status()
    return GoalsResponse(
        routes=s.routes, active_route=s.active_route, next_index=s.next_index, reached=s.reached,
        started_s=s.started_s, finished_s=s.finished_s,
        events=[GoalEvent.of(e) for e in s.events],
    )


@robot_router.get("/goals", response_model=GoalsResponse)
def get_goals(request: Request) -> GoalsResponse:
    return _goals_response(runtime_of(request))


@robot_router.post("/goals", response_model=GoalsResponse, dependencies=auth, responses=refusals(401, 409, 415))
def select_goals(body: GoalSelectRequest, request: Request) -> GoalsResponse:
    """Show a route's goals from its first (null clears them); not during a study trial (409:
    the trial's route is its condition's, and selecting would restart its timer)."""
    runtime = runtime_of(request)
    refuse_during_trial(request, f"a route change to {body.route}")
    try:
        runtime.goals.select(body.route)
    except UnknownRoute as exc:
        raise HTTPException(422, exc.args[0]) from None
    select_route = getattr(runtime.link, "select_route", None)  # the simulator times the study's task
    if select_route is not None and body.route is not None:
        select_route(body.route)
    return _goals_response(runtime)


router.include_router(robot_router)  # the default robot's, under /api/v1 (after every route above is on it)
