"""The report page: ``GET /experiments/{id}/report``, one self-contained HTML file."""

from __future__ import annotations

from fastapi import Query
from fastapi.responses import HTMLResponse

from app.auth.access import ExperimentViewer, experiment_grant
from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, make_router
from app.experiments import service as experiments
from app.reports import render

router = make_router(tags=["reports"])


@router.get("/experiments/{experiment_id}/report", response_class=HTMLResponse)
def report_page(
    grant: ExperimentViewer,
    db: DbSession,
    principal: CurrentPrincipal,
    trials: str | None = Query(
        None, description="trial ids for the trajectories, e.g. 1,2 (default: the first trial of each box size)"
    ),
    compare: int | None = Query(None, ge=1, le=2**31 - 1, description="another experiment's id (Tables 6-7)"),
    include_pilots: bool = Query(False, description="analyse the pilot sessions too (default: counted, left out)"),
    exclude_flagged: bool = Query(
        False, description="leave out the trials the stimulus-fidelity check flagged (default: counted, included)"
    ),
) -> HTMLResponse:
    """The self-contained HTML report, with a CSP of its own (see ``render.REPORT_CSP``)."""
    experiment = experiments.get_experiment(db, grant.experiment_id)
    other = None
    if compare is not None:  # the other experiment must be one the caller may see as well
        other = experiments.get_experiment(db, experiment_grant(db, principal, compare, "viewer").experiment_id)
    html = render.render_report(
        db,
        experiment,
        trial_ids=render.parse_trial_ids(trials),
        compare_with=other,
        include_pilots=include_pilots,
        exclude_flagged=exclude_flagged,
    )
    return HTMLResponse(html, headers={"Content-Security-Policy": render.REPORT_CSP})
