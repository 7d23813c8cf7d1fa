"""GET /api/v1/session: recording, replay and study state in one answer (the console polls it)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel

from rf.links.replay import ReplayLink
from server.routes.recording import RecordingStatus, ReplayState, _status
from server.routes.study import StudyStatus

router = APIRouter(prefix="/api/v1", tags=["recording"])


class SessionState(BaseModel):
    recording: RecordingStatus
    replay: ReplayState | None  # None: the link is not a replay
    study: StudyStatus | None  # None: no study loaded


@router.get("/session", response_model=SessionState)
def session_state(request: Request) -> SessionState:
    runtime = request.app.state.runtime
    link = runtime.link
    return SessionState(
        recording=_status(runtime.recording.status()),
        replay=ReplayState(**link.state()) if isinstance(link, ReplayLink) else None,
        study=StudyStatus(**runtime.study.status()) if runtime.study is not None else None,
    )
