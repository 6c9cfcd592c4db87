"""JSON API of subjects: a lab-wide register of codes; a record's notes and changes restricted (docs/access.md)."""

from __future__ import annotations

from fastapi import status

from app.auth.access import can_read_subject_notes, can_write_subject, readable_subject_ids
from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, EntityId, make_router
from app.errors import Forbidden
from app.subjects import service
from app.subjects.models import Subject
from app.subjects.schemas import SubjectCreate, SubjectPublic, SubjectUpdate

router = make_router(prefix="/api/v1/subjects", tags=["subjects"])


def _public(subject: Subject, notes_readable: bool) -> SubjectPublic:
    public = SubjectPublic.model_validate(subject)
    return public if notes_readable else public.model_copy(update={"notes": None})


@router.get("", response_model=list[SubjectPublic])
def list_subjects(db: DbSession, principal: CurrentPrincipal) -> list[SubjectPublic]:
    """Every subject (codes are lab-wide); ``notes`` only where the caller may read them, else null."""
    readable = readable_subject_ids(db, principal)
    return [_public(s, readable is None or s.id in readable) for s in service.list_subjects(db)]


@router.post("", response_model=SubjectPublic, status_code=status.HTTP_201_CREATED)
def create_subject(data: SubjectCreate, db: DbSession, principal: CurrentPrincipal) -> SubjectPublic:
    assert principal.user is not None
    subject = service.create_subject(db, data, actor=principal.actor, registered_by=principal.user.id)
    return _public(subject, True)


@router.get("/{subject_id}", response_model=SubjectPublic)
def get_subject(subject_id: EntityId, db: DbSession, principal: CurrentPrincipal) -> SubjectPublic:
    subject = service.get_subject(db, subject_id)
    return _public(subject, can_read_subject_notes(db, principal, subject_id))


@router.patch("/{subject_id}", response_model=SubjectPublic)
def update_subject(
    subject_id: EntityId, data: SubjectUpdate, db: DbSession, principal: CurrentPrincipal
) -> SubjectPublic:
    """Change a subject: for who registered it, experimenters of its experiments, and admins."""
    service.get_subject(db, subject_id)
    if not can_write_subject(db, principal, subject_id):
        raise Forbidden(
            "only who registered this subject, the experimenters of its experiments or an admin may change it"
        )
    return _public(service.update_subject(db, subject_id, data, actor=principal.actor), True)
