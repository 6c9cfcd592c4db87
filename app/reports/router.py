"""JSON API of the analysis: ``GET /api/v1/experiments/{id}/analysis``."""

from __future__ import annotations

from typing import Any

from fastapi import Query

from app.auth.access import ExperimentViewer, experiment_grant
from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, make_router
from app.experiments import service as experiments
from app.reports import service

router = make_router(prefix="/api/v1", tags=["reports"])


@router.get("/experiments/{experiment_id}/analysis")
def analysis_json(
    grant: ExperimentViewer,
    db: DbSession,
    principal: CurrentPrincipal,
    compare: int | None = Query(None, ge=1, le=2**31 - 1),
    include_pilots: bool = Query(False, description="analyse the pilot sessions too (default: counted, left out)"),
    exclude_flagged: bool = Query(
        False, description="leave out the trials the stimulus-fidelity check flagged (default: counted, included)"
    ),
) -> dict[str, Any]:
    """Every summary and ANOVA of the report, as ``assistlab analyze --json`` prints them."""
    experiment = experiments.get_experiment(db, grant.experiment_id)
    other = None
    if compare is not None:  # the other experiment must be one the caller may see as well
        other = experiments.get_experiment(db, experiment_grant(db, principal, compare, "viewer").experiment_id)
    return service.analyze(
        db, experiment, compare_with=other, include_pilots=include_pilots, exclude_flagged=exclude_flagged
    ).as_json()
