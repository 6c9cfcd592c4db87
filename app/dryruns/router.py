"""JSON API of dry runs: virtual subjects run an experiment's whole protocol."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query, Request, status
from fastapi.responses import JSONResponse

from app.auth.access import ExperimentExperimenter, ExperimentViewer
from app.auth.deps import CurrentPrincipal
from app.db import after_commit
from app.deps import DbSession, make_router
from app.dryruns import service
from app.dryruns.schemas import DryRunCreate, DryRunsPublic
from app.errors import Invalid
from app.sessions.runner import runner_of

router = make_router(prefix="/api/v1", tags=["dry runs"])


@router.post(
    "/experiments/{experiment_id}/dry-runs",
    response_model=DryRunsPublic,
    status_code=status.HTTP_202_ACCEPTED,
    responses={202: {"headers": {"Location": {"description": "the poll URL"}}}},
)
def start_dry_runs(
    grant: ExperimentExperimenter, request: Request, db: DbSession, principal: CurrentPrincipal, data: DryRunCreate
) -> JSONResponse:
    """``subjects`` virtual subjects, a session each, run in the background once created.

    202 with their progress; poll ``poll`` (also the ``Location`` header) until ``complete``.
    """
    runner = runner_of(request.app)
    created = service.create_dry_runs(db, grant.experiment_id, data.subjects, actor=principal.actor)
    ids = [s.id for s in created]

    def start() -> None:
        for session_id in ids:
            runner.start_dry_run(session_id, service.dry_run_session)

    after_commit(db, start)
    progress = service.dry_run_progress(db, grant.experiment_id, ids)
    return JSONResponse(
        progress.model_dump(mode="json"), status_code=status.HTTP_202_ACCEPTED, headers={"Location": progress.poll}
    )


@router.get("/experiments/{experiment_id}/dry-runs", response_model=DryRunsPublic)
def dry_run_progress(
    grant: ExperimentViewer,
    db: DbSession,
    sessions: Annotated[str | None, Query(max_length=2000, description="comma-separated session ids")] = None,
) -> DryRunsPublic:
    """How far the experiment's dry-run sessions are (those listed in ``sessions``, or all)."""
    ids = None
    if sessions is not None:
        try:
            ids = [int(part) for part in sessions.split(",") if part.strip()]
        except ValueError:
            raise Invalid("sessions", "must be session ids separated by commas") from None
    return service.dry_run_progress(db, grant.experiment_id, ids)
