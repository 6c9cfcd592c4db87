"""Pages of the subjects domain: the register (list and new), one subject's record and consent."""

from __future__ import annotations

from typing import Annotated

from fastapi import Form, Request
from fastapi.responses import RedirectResponse, Response
from pydantic import ValidationError

from app.auth.access import can_read_subject_notes, can_write_subject
from app.auth.deps import PageUser
from app.deps import DbSession, EntityId, make_router
from app.errors import AppError, Forbidden
from app.subjects import service
from app.subjects.schemas import SubjectCreate, SubjectUpdate
from app.web.forms import blank_to_none, field_errors
from app.web.templating import render

router = make_router(include_in_schema=False)

EMPTY = {"code": "", "age": "", "sex": "", "handedness": "", "notes": "", "consent": False, "consent_by": ""}


def _body(code: str, age: str, sex: str, handedness: str, notes: str, consent: str, consent_by: str, who: str) -> dict:
    body = {
        "code": code.strip(),
        "age": blank_to_none(age),
        "sex": blank_to_none(sex),
        "handedness": blank_to_none(handedness),
        "notes": notes,
    }
    if consent:
        body["consent"] = {"by": consent_by.strip() or who}
    return body


@router.get("/subjects")
def subjects_page(request: Request, db: DbSession, principal: PageUser) -> Response:
    return render(request, "subjects/list.html", {"subjects": service.list_subjects(db), "values": EMPTY, "errors": {}})


@router.post("/subjects")
def register_subject(
    request: Request,
    db: DbSession,
    principal: PageUser,
    code: Annotated[str, Form()] = "",
    age: Annotated[str, Form()] = "",
    sex: Annotated[str, Form()] = "",
    handedness: Annotated[str, Form()] = "",
    notes: Annotated[str, Form()] = "",
    consent: Annotated[str, Form()] = "",
    consent_by: Annotated[str, Form()] = "",
) -> Response:
    values = {
        "code": code,
        "age": age,
        "sex": sex,
        "handedness": handedness,
        "notes": notes,
        "consent": bool(consent),
        "consent_by": consent_by,
    }
    try:
        data = SubjectCreate.model_validate(
            _body(code, age, sex, handedness, notes, consent, consent_by, principal.actor)
        )
        assert principal.user is not None
        service.create_subject(db, data, actor=principal.actor, registered_by=principal.user.id)
    except (ValidationError, AppError) as exc:
        if isinstance(exc, AppError) and exc.status_code not in (409, 422):
            raise
        return render(
            request,
            "subjects/list.html",
            {"subjects": service.list_subjects(db), "values": values, "errors": field_errors(exc)},
            status_code=422,
        )
    return RedirectResponse("/subjects", status_code=303)


@router.get("/subjects/{subject_id}")
def subject_page(request: Request, subject_id: EntityId, db: DbSession, principal: PageUser) -> Response:
    """The subject's record; its notes and the form only for whom docs/access.md allows."""
    subject = service.get_subject(db, subject_id)
    access = {
        "can_read_notes": can_read_subject_notes(db, principal, subject_id),
        "can_edit": can_write_subject(db, principal, subject_id),
    }
    values = {
        "code": subject.code,
        "age": "" if subject.age is None else str(subject.age),
        "sex": subject.sex or "",
        "handedness": subject.handedness or "",
        "notes": subject.notes if access["can_read_notes"] else "",
        "consent": False,
        "consent_by": "",
    }
    context = {"subject": subject, "values": values, "errors": {}, "saved": False, **access}
    return render(request, "subjects/edit.html", context)


@router.post("/subjects/{subject_id}")
def update_subject(
    request: Request,
    subject_id: EntityId,
    db: DbSession,
    principal: PageUser,
    code: Annotated[str, Form()] = "",
    age: Annotated[str, Form()] = "",
    sex: Annotated[str, Form()] = "",
    handedness: Annotated[str, Form()] = "",
    notes: Annotated[str, Form()] = "",
    consent: Annotated[str, Form()] = "",
    consent_by: Annotated[str, Form()] = "",
) -> Response:
    subject = service.get_subject(db, subject_id)
    if not can_write_subject(db, principal, subject_id):
        raise Forbidden(
            "only who registered this subject, the experimenters of its experiments or an admin may change it"
        )
    values = {
        "code": code,
        "age": age,
        "sex": sex,
        "handedness": handedness,
        "notes": notes,
        "consent": bool(consent),
        "consent_by": consent_by,
    }
    try:
        data = SubjectUpdate.model_validate(
            _body(code, age, sex, handedness, notes, consent, consent_by, principal.actor)
        )
        service.update_subject(db, subject_id, data, actor=principal.actor)
    except (ValidationError, AppError) as exc:
        if isinstance(exc, AppError) and exc.status_code not in (409, 422):
            raise
        return render(
            request,
            "subjects/edit.html",
            {
                "subject": subject,
                "values": values,
                "errors": field_errors(exc),
                "saved": False,
                "can_read_notes": True,
                "can_edit": True,
            },
            status_code=422,
        )
    return RedirectResponse(f"/subjects/{subject_id}?saved=1", status_code=303)
