"""JSON API of power analyses: start one (202 and the URL to poll), read it, cancel it."""

from __future__ import annotations

from fastapi import Request, Response, status

from app.auth.access import ExperimentExperimenter, ExperimentViewer
from app.auth.deps import CurrentPrincipal
from app.db import after_commit
from app.deps import DbSession, make_router
from app.power import service
from app.power.jobs import jobs_of
from app.power.schemas import PowerCreate, PowerRunPublic

router = make_router(prefix="/api/v1", tags=["power"])


@router.get("/experiments/{experiment_id}/power", response_model=PowerRunPublic)
def get_power(experiment: ExperimentViewer, db: DbSession) -> PowerRunPublic:
    """The newest power analysis: its progress, or its stored result once ``complete``."""
    return service.public(service.latest_run(db, experiment.experiment_id))


@router.post("/experiments/{experiment_id}/power", response_model=PowerRunPublic, status_code=status.HTTP_202_ACCEPTED)
def start_power(
    request: Request,
    experiment: ExperimentExperimenter,
    data: PowerCreate,
    db: DbSession,
    principal: CurrentPrincipal,
    response: Response,
) -> PowerRunPublic:
    """Start a power analysis of a draft experiment; poll the ``Location`` for its progress."""
    jobs = jobs_of(request.app)
    run = service.start_run(db, experiment.experiment_id, data, actor=principal.actor)
    run_id = run.id
    after_commit(db, lambda: jobs.start(run_id))
    response.headers["Location"] = service.poll_url(experiment.experiment_id)
    return service.public(run)


@router.post("/experiments/{experiment_id}/power/cancel", response_model=PowerRunPublic)
def cancel_power(experiment: ExperimentExperimenter, db: DbSession, principal: CurrentPrincipal) -> PowerRunPublic:
    """Ask the running analysis to stop; it ends ``cancelled`` within a task's time."""
    return service.public(service.request_cancel(db, experiment.experiment_id, actor=principal.actor))
