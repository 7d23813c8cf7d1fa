"""REST routes of session recording and replay: /api/v1/recording/*, /api/v1/replay/*.

State-changing routes take JSON bodies and the token, like driving.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, status
from pydantic import BaseModel, Field

from rf.links.replay import ReplayLink
from server.auth import require_token
from server.models import _Request
from server.recording import RecordingBusy
from server.runtime import Runtime

router = APIRouter(prefix="/api/v1", tags=["recording"])
auth = [Depends(require_token)]


class RecordingStartRequest(_Request):
    # A real file name in the record dir: no separators, and no leading dot (".", ".." and hidden files).
    name: str | None = Field(None, min_length=1, max_length=100, pattern=r"^[\w-][\w.-]*$",
                             description="file name without .mcap (default: session-<UTC time>); in the record "
                                         "dir; letters, digits, _ - and ., not starting with a dot")


class EmptyRequest(_Request):
    pass


class RecordingStatus(BaseModel):
    recording: bool
    path: str | None = None
    duration_s: float = 0.0
    written: dict[str, int] = Field(default_factory=dict, description="messages per topic")
    dropped: dict[str, int] = Field(default_factory=dict, description="frames dropped per topic (writer behind)")
    bytes: dict[str, int] = Field(default_factory=dict, description="bytes per topic before compression")
    flushes: int = Field(0, description="chunks closed and flushed to the OS")
    max_flush_interval_s: float | None = Field(None, description="longest time between two flushes so far")
    max_at_risk_s: float | None = Field(None, description="most receipt time a kill would have lost so far: at a "
                                        "flush, from its chunk's oldest message to the flush")
    max_chunk_bytes: int | None = Field(None, description="largest flushed chunk (compressed, with its index)")
    error: str | None = Field(None, description="why the writer stopped; the session goes on unrecorded")


class ReplayPauseRequest(_Request):
    paused: bool


class ReplaySeekRequest(_Request):
    position_s: float = Field(ge=0.0, description="seconds after the recording's start")


class ReplayRateRequest(_Request):
    rate: float = Field(gt=0.0, le=50.0)


class ReplayState(BaseModel):
    file: str
    position_s: float
    duration_s: float
    rate: float
    paused: bool
    skipped_frames: int = Field(0, description="camera frames skipped undecoded, reached too late to show (above 1×)")
    finished: bool
    loop: bool


def _runtime(request: Request) -> Runtime:
    return request.app.state.runtime


def _status(stats: dict | None) -> RecordingStatus:
    if stats is None:
        return RecordingStatus(recording=False)
    return RecordingStatus(**{k: v for k, v in stats.items() if k in RecordingStatus.model_fields})


@router.get("/recording", response_model=RecordingStatus)
def recording_status(request: Request) -> RecordingStatus:
    return _status(_runtime(request).recording.status())


@router.post("/recording/start", response_model=RecordingStatus, dependencies=auth,
             responses={409: {"description": "already recording"}})
def recording_start(body: RecordingStartRequest, request: Request) -> RecordingStatus:
    control = _runtime(request).recording
    try:
        control.start(body.name)
    except RecordingBusy as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except FileExistsError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, f"a recording {exc.filename} exists already") from None
    return _status(control.status())


@router.post("/recording/stop", response_model=RecordingStatus, dependencies=auth,
             responses={409: {"description": "not recording"}})
def recording_stop(body: EmptyRequest, request: Request) -> RecordingStatus:
    stats = _runtime(request).recording.stop()
    if stats is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "not recording")
    return _status(stats)


def _replay(request: Request) -> ReplayLink:
    link = _runtime(request).link
    if not isinstance(link, ReplayLink):
        raise HTTPException(status.HTTP_409_CONFLICT, "this server is not replaying (link.type is not replay)")
    return link


@router.get("/replay", response_model=ReplayState)
def replay_state(request: Request) -> ReplayState:
    return ReplayState(**_replay(request).state())


@router.post("/replay/pause", response_model=ReplayState, dependencies=auth)
def replay_pause(body: ReplayPauseRequest, request: Request) -> ReplayState:
    link = _replay(request)
    link.pause(body.paused)
    return ReplayState(**link.state())


@router.post("/replay/seek", response_model=ReplayState, dependencies=auth)
def replay_seek(body: ReplaySeekRequest, request: Request) -> ReplayState:
    link = _replay(request)
    try:
        link.seek(body.position_s)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    return ReplayState(**link.state())


@router.post("/replay/rate", response_model=ReplayState, dependencies=auth)
def replay_rate(body: ReplayRateRequest, request: Request) -> ReplayState:
    link = _replay(request)
    link.set_rate(body.rate)
    return ReplayState(**link.state())
