"""REST routes of the study runner: /api/v1/study/* (state-changing ones: JSON body and the token)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, status

from server.recording import RecordingBusy
from pydantic import BaseModel, Field

from rf.robot import CommandRejected
from rf.study.design import StudyError
from server.auth import require_token
from server.models import _Request
from server.study import StudyRunner

router = APIRouter(prefix="/api/v1/study", tags=["study"])
auth = [Depends(require_token)]


class ParticipantRequest(_Request):
    participant: int = Field(ge=1, description="1-based participant number (the row of the assignment)")


class StartRequest(_Request):
    pass


class AbortRequest(_Request):
    reason: str = Field(min_length=1, max_length=300, description="why: logged in the results CSV")


class StudyStatus(BaseModel):
    study: str
    participants: int
    phase: str = Field(description="idle | ready | running | done")
    participant: int | None
    trial: dict | None = Field(description="participant, position, condition, route of the trial ready or running")
    condition: dict | None = Field(description="the enforced settings: layers, camera, caps")
    elapsed_s: float | None
    results: str
    last_result: dict | None


def _runner(request: Request) -> StudyRunner:
    runner = request.app.state.runtime.study
    if runner is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "no study is loaded (rf serve --study STUDY.yaml)")
    return runner


def _act(action) -> StudyStatus:
    try:
        return StudyStatus(**action())
    except (StudyError, CommandRejected, RecordingBusy) as exc:  # (a trial records: a busy recorder refuses)
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None


@router.get("", response_model=StudyStatus)
def study_status(request: Request) -> StudyStatus:
    return StudyStatus(**_runner(request).status())


@router.post("/participant", response_model=StudyStatus, dependencies=auth)
def study_participant(body: ParticipantRequest, request: Request) -> StudyStatus:
    """Choose the participant: their next trial's condition is enforced, the robot put at its start."""
    runner = _runner(request)
    return _act(lambda: runner.select_participant(body.participant))


@router.post("/start", response_model=StudyStatus, dependencies=auth)
def study_start(body: StartRequest, request: Request) -> StudyStatus:
    """Show the first goal: the timer and the trial's recording start."""
    runner = _runner(request)
    return _act(runner.start)


@router.post("/abort", response_model=StudyStatus, dependencies=auth)
def study_abort(body: AbortRequest, request: Request) -> StudyStatus:
    """Abort the running trial (logged with the reason); the same trial is ready to repeat."""
    runner = _runner(request)
    return _act(lambda: runner.abort(body.reason))
