"""Pages of the experiments domain: the list, a new experiment (preset, file or JSON), one experiment."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import File, Form, Request, UploadFile
from fastapi.responses import RedirectResponse, Response
from pydantic import ValidationError

from app.auth.access import Grant, PageExperimentExperimenter, PageExperimentOwner, PageExperimentViewer
from app.auth.deps import PageUser
from app.dashboard import views as dashboard
from app.db import after_commit
from app.deps import DbSession, EntityId, make_router, read_transaction
from app.dryruns.service import create_dry_runs, dry_run_session
from app.errors import AppError, Invalid
from app.experiments import members, service
from app.experiments.schemas import ExperimentCreate
from app.protocols import Protocol
from app.sessions import service as sessions
from app.sessions.runner import runner_of
from app.sessions.schemas import SessionCreate
from app.subjects import service as subjects
from app.web.forms import blank_to_none, field_errors
from app.web.templating import render

router = make_router(include_in_schema=False)

MAX_PROTOCOL_BYTES = 1_000_000


@router.get("/")
def experiments_page(request: Request, db: DbSession, principal: PageUser) -> Response:
    """The experiments the caller is a member of (an admin: all)."""
    assert principal.user is not None
    visible = service.list_experiments(db, user_id=principal.user.id, admin=principal.is_admin)
    return render(request, "experiments/list.html", {"experiments": visible})


def _new_form(request: Request, *, values: dict, errors: dict, status_code: int = 200) -> Response:
    presets = service.list_presets()
    return render(
        request,
        "experiments/new.html",
        {
            "presets": presets,
            "values": values,
            "errors": errors,
            "preset_json": {p.name: json.dumps(p.protocol, indent=2) for p in presets},
        },
        status_code=status_code,
    )


@router.get("/experiments/new")
def new_experiment_page(request: Request, principal: PageUser, preset: str = "rahman2011-exp1") -> Response:
    values = {"name": "", "description": "", "source": "preset", "preset": preset, "protocol_json": "", "seed": ""}
    return _new_form(request, values=values, errors={})


def _protocol_field(path: str) -> str:
    return "protocol" if path.startswith("protocol") else ("source" if path == "body" else path.split(".")[0])


def _chosen_source(source: str, upload: UploadFile | None, text: str) -> str:
    """The protocol source the form means: the selected one, or the file or JSON given
    without selecting it (never a silent fall back to the preset)."""
    has_file, has_text = upload is not None and bool(upload.filename), bool(text.strip())
    if source == "file" and (has_file or not has_text):
        return "file"
    if source == "json" and (has_text or not has_file):
        return "json"
    if has_file and has_text:
        raise Invalid("source", "has both a protocol file and pasted JSON: select the one to use")
    if has_file:
        return "file"
    if has_text:
        return "json"
    return "preset" if source == "preset" else source


def _read_protocol(source: str, upload: UploadFile | None, text: str) -> object:
    if source == "file":
        if upload is None or not upload.filename:
            raise Invalid("protocol", "is required: choose a protocol file")
        raw = upload.file.read(MAX_PROTOCOL_BYTES + 1)
        if len(raw) > MAX_PROTOCOL_BYTES:
            raise Invalid("protocol", "must be at most 1 MB")
    else:
        raw = text.encode()
        if not raw.strip():
            raise Invalid("protocol", "is required: paste a protocol")
    try:
        return json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise Invalid("protocol", f"is not valid JSON ({exc})") from exc
    except RecursionError as exc:  # a hostile file nested thousands deep
        raise Invalid("protocol", "is nested too deeply to be a protocol") from exc


@router.post("/experiments/new")
def create_experiment(
    request: Request,
    db: DbSession,
    principal: PageUser,
    name: Annotated[str, Form()] = "",
    description: Annotated[str, Form()] = "",
    source: Annotated[str, Form()] = "preset",
    preset: Annotated[str, Form()] = "",
    protocol_json: Annotated[str, Form()] = "",
    seed: Annotated[str, Form()] = "",
    protocol_file: Annotated[UploadFile | None, File()] = None,
) -> Response:
    """Create from a preset, an uploaded protocol file or pasted JSON; errors beside their fields."""
    values = {
        "name": name,
        "description": description,
        "source": source,
        "preset": preset,
        "protocol_json": protocol_json,
        "seed": seed,
    }
    try:
        source = _chosen_source(source, protocol_file, protocol_json)
        values["source"] = source
        body: dict = {"name": name.strip(), "description": description, "seed": blank_to_none(seed)}
        if source == "preset":
            body["preset"] = preset
        else:
            body["protocol"] = _read_protocol(source, protocol_file, protocol_json)
        assert principal.user is not None
        experiment = service.create_experiment(
            db, ExperimentCreate.model_validate(body), actor=principal.actor, owner_id=principal.user.id
        )
    except (ValidationError, AppError) as exc:
        return _new_form(request, values=values, errors=field_errors(exc, _protocol_field), status_code=422)
    return RedirectResponse(f"/experiments/{experiment.id}", status_code=303)


def _experiment_context(db: DbSession, grant: Grant, principal: PageUser) -> dict:
    experiment_id = grant.experiment_id
    assert principal.user is not None
    user_id, admin = principal.user.id, principal.is_admin
    experiment = service.public(db, service.get_experiment(db, experiment_id), grant.role)
    protocol = Protocol.model_validate(experiment.protocol)
    session_rows = dashboard.session_rows(db, experiment_id)
    taken = {s.subject_id for s in session_rows}
    virtual = sessions.virtual_subject_ids(db)
    free = [s for s in subjects.list_subjects(db) if s.id not in taken]
    return {
        "experiment": experiment,
        "protocol": protocol,
        "sessions": session_rows,
        "allocation": sessions.experiment_allocation(db, experiment_id),
        "free_subjects": [s for s in free if s.id not in virtual],
        "free_virtual_subjects": [s for s in free if s.id in virtual],
        "other_experiments": [
            e for e in service.list_experiments(db, user_id=user_id, admin=admin) if e.id != experiment_id
        ],
        "polling": any(s.status == "running" for s in session_rows),
        "members": members.list_members(db, experiment_id),
        "can_run": grant.can_run,
        "is_owner": grant.is_owner,
        "member_errors": {},
    }


@router.get("/experiments/{experiment_id}")
def experiment_page(request: Request, grant: PageExperimentViewer, db: DbSession, principal: PageUser) -> Response:
    """The protocol, the sessions with their progress (the ``sessions`` block polls while one runs), the members."""
    context = _experiment_context(db, grant, principal)
    return render(request, "experiments/detail.html", {**context, "errors": {}}, fragment="sessions")


@router.post("/experiments/{experiment_id}/sessions")
def start_session(
    request: Request,
    grant: PageExperimentExperimenter,
    db: DbSession,
    principal: PageUser,
    subject_id: Annotated[str, Form()] = "",
    operator: Annotated[str, Form()] = "person",
    pilot: Annotated[str, Form(max_length=10)] = "",
) -> Response:

    try:
        data = SessionCreate.model_validate(
            {"subject_id": blank_to_none(subject_id), "operator": operator, "pilot": pilot == "on"}
        )
        with read_transaction(request) as read_db:  # the schedule is built outside the write turn
            prepared = sessions.prepare_schedule(read_db, grant.experiment_id, data.subject_id)
        session = sessions.create_session(db, grant.experiment_id, data, actor=principal.actor, prepared=prepared)
    except (ValidationError, AppError) as exc:
        if isinstance(exc, AppError) and exc.status_code not in (409, 422):
            raise
        context = _experiment_context(db, grant, principal)
        return render(request, "experiments/detail.html", {**context, "errors": field_errors(exc)}, status_code=422)
    return RedirectResponse(f"/sessions/{session.id}", status_code=303)


@router.post("/experiments/{experiment_id}/dry-run")
def start_dry_run(request: Request, grant: PageExperimentExperimenter, db: DbSession, principal: PageUser) -> Response:
    """A new virtual subject, its session, and the dry run started once that has committed."""

    runner = runner_of(request.app)
    (session,) = create_dry_runs(db, grant.experiment_id, 1, actor=principal.actor)
    session_id = session.id
    after_commit(db, lambda: runner.start_dry_run(session_id, dry_run_session))
    return RedirectResponse(f"/sessions/{session.id}", status_code=303)


@router.post("/experiments/{experiment_id}/members")
def add_member(
    request: Request,
    grant: PageExperimentOwner,
    db: DbSession,
    principal: PageUser,
    username: Annotated[str, Form(max_length=64)] = "",
    role: Annotated[str, Form(max_length=20)] = "viewer",
) -> Response:
    """Add a user (by username) or change a member's role; errors beside the form."""
    try:
        members.add_by_username(db, grant.experiment_id, username, role, actor=principal.actor)
    except AppError as exc:
        if exc.status_code not in (404, 409, 422):
            raise
        context = _experiment_context(db, grant, principal)
        context["member_errors"] = {"username": [exc.message]}
        return render(request, "experiments/detail.html", {**context, "errors": {}}, status_code=exc.status_code)
    return RedirectResponse(f"/experiments/{grant.experiment_id}#members", status_code=303)


@router.post("/experiments/{experiment_id}/members/{user_id}/remove")
def remove_member(grant: PageExperimentOwner, user_id: EntityId, db: DbSession, principal: PageUser) -> Response:
    members.remove(db, grant.experiment_id, user_id, actor=principal.actor)
    return RedirectResponse(f"/experiments/{grant.experiment_id}#members", status_code=303)
