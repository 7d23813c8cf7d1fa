"""REST routes of the study runner: /api/v1/study/* (state-changing ones: JSON body and the token)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, status

from server.recording import RecordingBusy
from pydantic import BaseModel, Field

from rf.robot import CommandRejected
from rf.study.design import StudyError
from server.audit import client_of
from server.auth import require_token
from server.models import _Request
from server.study import StudyRunner

router = APIRouter(prefix="/api/v1/study", tags=["study"])
auth = [Depends(require_token)]


LeaseId = Field(None, min_length=1, max_length=64,
                description="the drive lease's id: while a lease is held, study actions are its holder's")


class ParticipantRequest(_Request):
    participant: int = Field(ge=1, description="1-based participant number (the row of the assignment)")
    lease_id: str | None = LeaseId


class StartRequest(_Request):
    practice: bool = Field(False, description="a practice run of the ready trial's condition (logged, not "
                           "counted; the same trial is ready again afterwards)")
    lease_id: str | None = LeaseId


class AbortRequest(_Request):
    reason: str = Field(min_length=1, max_length=300, description="why: logged in the results CSV")
    lease_id: str | None = LeaseId


class RedoRequest(_Request):
    participant: int = Field(ge=1)
    position: int = Field(ge=1, description="1-based position of the trial in the participant's session")
    lease_id: str | None = LeaseId


class StudyStatus(BaseModel):
    study: str
    participants: int
    phase: str = Field(description="idle | preparing (the robot being put at the start) | ready | running | done")
    participant: int | None
    trial: dict | None = Field(description="participant, position, condition, route of the trial ready or running")
    condition: dict | None = Field(description="the enforced settings: layers, camera, caps")
    elapsed_s: float | None
    practice: bool = Field(description="the running trial is a practice run")
    redo: bool = Field(description="the ready or running trial repeats a completed one")
    results: str
    last_result: dict | None


def _runner(request: Request) -> StudyRunner:
    runner = request.app.state.runtime.study
    if runner is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "no study is loaded (rf serve --study STUDY.yaml)")
    return runner


def _act(request: Request, runner: StudyRunner, name: str, lease_id: str | None, action) -> StudyStatus:
    try:
        runner.check_driver(lease_id, name, client_of(request))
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
    return _act(request, runner, "participant", body.lease_id, lambda: runner.select_participant(body.participant))


@router.post("/start", response_model=StudyStatus, dependencies=auth)
def study_start(body: StartRequest, request: Request) -> StudyStatus:
    """From the trial's known start state: its recording starts, then the first goal shows and the
    timer starts."""
    runner = _runner(request)
    return _act(request, runner, "start", body.lease_id, lambda: runner.start(practice=body.practice))


@router.post("/abort", response_model=StudyStatus, dependencies=auth)
def study_abort(body: AbortRequest, request: Request) -> StudyStatus:
    """Abort the running trial (logged with the reason); the same trial is ready to repeat."""
    runner = _runner(request)
    return _act(request, runner, "abort", body.lease_id, lambda: runner.abort(body.reason))


@router.post("/redo", response_model=StudyStatus, dependencies=auth)
def study_redo(body: RedoRequest, request: Request) -> StudyStatus:
    """Make a participant's trial ready again, completed or not (logged; its new row is marked redo)."""
    runner = _runner(request)
    return _act(request, runner, "redo", body.lease_id, lambda: runner.redo(body.participant, body.position))
