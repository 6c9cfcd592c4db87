"""The power page of an experiment: plan a study (start, follow, cancel), then its curves and table."""

from __future__ import annotations

from typing import Annotated

from fastapi import Form, Request
from fastapi.responses import RedirectResponse, Response
from pydantic import ValidationError

from app.auth.access import Grant, PageExperimentExperimenter, PageExperimentViewer
from app.auth.deps import PageUser
from app.db import after_commit
from app.deps import DbSession, make_router
from app.errors import AppError, Invalid
from app.experiments import service as experiments
from app.power import service
from app.power.jobs import jobs_of
from app.power.schemas import DEFAULT_SUBJECTS, PowerCreate
from app.power.svg import power_curves
from app.web.forms import blank_to_none, field_errors
from app.web.templating import render

router = make_router(include_in_schema=False)


def _context(db: DbSession, grant: Grant, *, values: dict | None = None, errors: dict | None = None) -> dict:
    experiment = experiments.get_experiment(db, grant.experiment_id)
    run = service.find_latest(db, grant.experiment_id)
    view = service.public(run) if run is not None else None
    result = view.result if view is not None else None
    # the form offers the newest run's request again (or the defaults)
    defaults = {
        "subjects": ", ".join(str(n) for n in (view.subjects if view else DEFAULT_SUBJECTS)),
        "studies": str(view.studies if view else 1000),
        "alpha": str(view.alpha if view else 0.05),
        "seed": str(view.seed) if view else "",
        "pse_shift": f"{100 * view.pse_shift:g}" if view else "0",
    }
    return {
        "experiment": experiment,
        "run": view,
        "result": result,
        "figures": power_curves(result) if result else [],
        "can_run": grant.can_run,
        "is_draft": experiment.status == "draft",
        "adaptive": experiments.parsed_protocol(experiment).instruments.adaptive_method is not None,
        "polling": view is not None and view.status == "running",
        "values": values or defaults,
        "errors": errors or {},
    }


@router.get("/experiments/{experiment_id}/power")
def power_page(request: Request, grant: PageExperimentViewer, db: DbSession) -> Response:
    """The form, the running analysis's progress (the ``progress`` block polls) and the stored result."""
    return render(request, "power/power.html", _context(db, grant), fragment="progress")


def _sizes(text: str) -> list[int]:
    try:
        return [int(part) for part in text.replace(";", ",").split(",") if part.strip()]
    except ValueError:
        raise Invalid("subjects", "must be whole numbers separated by commas, e.g. 6, 10, 20, 30") from None


def _percent(field: str, text: str) -> float:
    try:
        return float(text.strip().rstrip("%").strip()) / 100.0
    except ValueError:
        raise Invalid(field, "must be a percentage, e.g. 5 or -3") from None


@router.post("/experiments/{experiment_id}/power")
def start_power(
    request: Request,
    grant: PageExperimentExperimenter,
    db: DbSession,
    principal: PageUser,
    subjects: Annotated[str, Form(max_length=200)] = "",
    studies: Annotated[str, Form(max_length=20)] = "",
    alpha: Annotated[str, Form(max_length=20)] = "",
    seed: Annotated[str, Form(max_length=30)] = "",
    pse_shift: Annotated[str, Form(max_length=20)] = "",
) -> Response:
    """Start the analysis from the form; errors beside their fields."""
    values = {"subjects": subjects, "studies": studies, "alpha": alpha, "seed": seed, "pse_shift": pse_shift}
    try:
        jobs = jobs_of(request.app)
        body = {"subjects": _sizes(subjects), "studies": blank_to_none(studies), "alpha": blank_to_none(alpha)}
        body = {k: v for k, v in body.items() if v is not None}
        if blank_to_none(seed) is not None:
            body["seed"] = seed.strip()
        if blank_to_none(pse_shift) is not None:
            body["pse_shift"] = _percent("pse_shift", pse_shift)
        run = service.start_run(db, grant.experiment_id, PowerCreate.model_validate(body), actor=principal.actor)
    except (ValidationError, AppError) as exc:
        if isinstance(exc, AppError) and exc.status_code not in (409, 422):
            raise
        status = 409 if isinstance(exc, AppError) and exc.status_code == 409 else 422
        context = _context(db, grant, values=values, errors=field_errors(exc))
        return render(request, "power/power.html", context, status_code=status)
    run_id = run.id
    after_commit(db, lambda: jobs.start(run_id))
    return RedirectResponse(f"/experiments/{grant.experiment_id}/power", status_code=303)


@router.post("/experiments/{experiment_id}/power/cancel")
def cancel_power(request: Request, grant: PageExperimentExperimenter, db: DbSession, principal: PageUser) -> Response:
    service.request_cancel(db, grant.experiment_id, actor=principal.actor)
    return RedirectResponse(f"/experiments/{grant.experiment_id}/power", status_code=303)
