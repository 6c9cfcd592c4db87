"""JSON API of sessions and their trials."""

from __future__ import annotations

from fastapi import Request, status

from app.auth.access import (
    ExperimentExperimenter,
    ExperimentViewer,
    SessionExperimenter,
    SessionViewer,
    TrialExperimenter,
    TrialViewer,
)
from app.auth.deps import CurrentPrincipal
from app.db import after_commit
from app.deps import DbSession, make_router, read_transaction
from app.responses import adaptive
from app.responses import service as responses
from app.sessions import calibration, service
from app.sessions.runner import runner_of
from app.sessions.schemas import (
    ForceCalibrationCreate,
    ForceCalibrationPublic,
    SessionAbandon,
    SessionCreate,
    SessionPublic,
    TrialPublic,
    TrialRerun,
)

router = make_router(prefix="/api/v1", tags=["sessions"])


@router.get("/experiments/{experiment_id}/sessions", response_model=list[SessionPublic])
def list_sessions(experiment: ExperimentViewer, db: DbSession) -> list[SessionPublic]:
    return [service.session_public(db, s) for s in service.list_sessions(db, experiment.experiment_id)]


@router.post("/experiments/{experiment_id}/sessions", response_model=SessionPublic, status_code=status.HTTP_201_CREATED)
def create_session(
    request: Request,
    experiment: ExperimentExperimenter,
    data: SessionCreate,
    db: DbSession,
    principal: CurrentPrincipal,
) -> SessionPublic:
    with read_transaction(request) as read_db:  # the schedule is built outside the write turn
        prepared = service.prepare_schedule(read_db, experiment.experiment_id, data.subject_id)
    session = service.create_session(db, experiment.experiment_id, data, actor=principal.actor, prepared=prepared)
    return service.session_public(db, session)


@router.get("/sessions/{session_id}", response_model=SessionPublic)
def get_session(session: SessionViewer, db: DbSession) -> SessionPublic:
    return service.session_public(db, service.get_session(db, session.session_id))


@router.post("/sessions/{session_id}/abandon", response_model=SessionPublic)
def abandon_session(
    session: SessionExperimenter, data: SessionAbandon, db: DbSession, principal: CurrentPrincipal
) -> SessionPublic:
    abandoned = service.abandon_session(db, session.session_id, actor=principal.actor, reason=data.reason)
    return service.session_public(db, abandoned)


@router.post("/sessions/{session_id}/pause", response_model=SessionPublic)
def pause_session(session: SessionExperimenter, db: DbSession, principal: CurrentPrincipal) -> SessionPublic:
    """running → paused: runs are refused (409) until the session is resumed."""
    return service.session_public(db, service.pause_session(db, session.session_id, actor=principal.actor))


@router.post("/sessions/{session_id}/resume", response_model=SessionPublic)
def resume_session(session: SessionExperimenter, db: DbSession, principal: CurrentPrincipal) -> SessionPublic:
    """paused → running."""
    return service.session_public(db, service.resume_session(db, session.session_id, actor=principal.actor))


@router.get("/sessions/{session_id}/force-calibrations", response_model=list[ForceCalibrationPublic])
def list_force_calibrations(session: SessionViewer, db: DbSession) -> list[ForceCalibrationPublic]:
    """The session's force calibrations, oldest first."""
    return [ForceCalibrationPublic.model_validate(c) for c in calibration.calibrations(db, session.session_id)]


@router.post(
    "/sessions/{session_id}/force-calibrations",
    response_model=ForceCalibrationPublic,
    status_code=status.HTTP_201_CREATED,
)
def calibrate_force(
    session: SessionExperimenter,
    data: ForceCalibrationCreate,
    request: Request,
    db: DbSession,
    principal: CurrentPrincipal,
) -> ForceCalibrationPublic:
    """Take a force calibration: the reference weight is on the handle; the rig holds still
    for 1 s, then reads the tare once the weight is lifted off (docs/rig.md)."""
    with read_transaction(request) as read_db:
        setup = calibration.prepare(read_db, session.session_id, runner_of(request.app).config)
    result = calibration.measure(setup, data.reference_mass_kg)  # the rig works outside any transaction
    return ForceCalibrationPublic.model_validate(calibration.record(db, setup, result, actor=principal.actor))


@router.get("/trials/{trial_id}", response_model=TrialPublic)
def get_trial(grant: TrialViewer, db: DbSession) -> TrialPublic:
    trial = service.get_trial(db, grant.trial_id)
    return service.trial_public(trial, responses=responses.open_responses(db, trial.id), provenance=True)


@router.post("/trials/{trial_id}/run", response_model=TrialPublic, status_code=status.HTTP_202_ACCEPTED)
def run_trial(grant: TrialExperimenter, request: Request, db: DbSession, principal: CurrentPrincipal) -> TrialPublic:
    """Start the trial on the rig; 202 with state ``running``. Poll the trial (or the
    session) until it is ``awaiting_responses`` or ``faulted``."""
    trial_id = grant.trial_id
    assert trial_id is not None
    runner = runner_of(request.app)
    with read_transaction(request) as read_db:  # an optimize trial's model fit, outside the write turn
        adaptive.prepare_run(read_db, trial_id)
    trial = adaptive.begin_run(db, trial_id, actor=principal.actor)
    after_commit(db, lambda: runner.submit(trial_id))
    return service.trial_public(trial)


@router.post("/trials/{trial_id}/rerun", response_model=TrialPublic, status_code=status.HTTP_201_CREATED)
def rerun_trial(
    grant: TrialExperimenter, db: DbSession, principal: CurrentPrincipal, data: TrialRerun | None = None
) -> TrialPublic:
    """A new attempt of a faulted or spoiled trial; the old attempt is kept (superseded)."""
    assert grant.trial_id is not None
    new = adaptive.rerun_trial(db, grant.trial_id, actor=principal.actor, reason=data.reason if data else "")
    return service.trial_public(new)
