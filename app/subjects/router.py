"""JSON API of subjects."""

from __future__ import annotations

from fastapi import status

from app.auth.deps import CurrentPrincipal
from app.deps import DbSession, EntityId, make_router
from app.subjects import service
from app.subjects.schemas import SubjectCreate, SubjectPublic, SubjectUpdate

router = make_router(prefix="/api/v1/subjects", tags=["subjects"])


@router.get("", response_model=list[SubjectPublic])
def list_subjects(db: DbSession, principal: CurrentPrincipal) -> list[SubjectPublic]:
    return [SubjectPublic.model_validate(s) for s in service.list_subjects(db)]


@router.post("", response_model=SubjectPublic, status_code=status.HTTP_201_CREATED)
def create_subject(data: SubjectCreate, db: DbSession, principal: CurrentPrincipal) -> SubjectPublic:
    return SubjectPublic.model_validate(service.create_subject(db, data, actor=principal.actor))


@router.get("/{subject_id}", response_model=SubjectPublic)
def get_subject(subject_id: EntityId, db: DbSession, principal: CurrentPrincipal) -> SubjectPublic:
    return SubjectPublic.model_validate(service.get_subject(db, subject_id))


@router.patch("/{subject_id}", response_model=SubjectPublic)
def update_subject(
    subject_id: EntityId, data: SubjectUpdate, db: DbSession, principal: CurrentPrincipal
) -> SubjectPublic:
    return SubjectPublic.model_validate(service.update_subject(db, subject_id, data, actor=principal.actor))
