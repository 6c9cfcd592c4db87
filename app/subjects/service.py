"""Rules of subjects: unique pseudonymous codes, consent records."""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import utcnow
from app.errors import Conflict, NotFound
from app.subjects.models import Subject
from app.subjects.schemas import Consent, SubjectCreate, SubjectUpdate

_FIELDS = ("code", "age", "sex", "handedness", "notes", "consent_at", "consent_by")


def _snapshot(s: Subject) -> dict[str, Any]:
    return {f: getattr(s, f) for f in _FIELDS}


def list_subjects(db: Session) -> list[Subject]:
    return list(db.scalars(select(Subject).order_by(Subject.code)))


def get_subject(db: Session, subject_id: int) -> Subject:
    subject = db.get(Subject, subject_id)
    if subject is None:
        raise NotFound(f"subject {subject_id} not found")
    return subject


def get_by_code(db: Session, code: str) -> Subject | None:
    """The subject with this code, ignoring case (``s01`` finds ``S01``)."""
    return db.scalars(select(Subject).where(func.lower(Subject.code) == code.lower())).first()


def _check_code_free(db: Session, code: str, *, except_id: int | None = None) -> None:
    existing = get_by_code(db, code)
    if existing is not None and existing.id != except_id:
        same = "" if existing.code == code else f" (codes are unique ignoring case: {existing.code!r} exists)"
        raise Conflict(f"a subject with code {code!r} already exists{same}", field="code")


def _apply_consent(subject: Subject, consent: Consent) -> None:
    subject.consent_at = consent.given_at or utcnow()
    if subject.consent_at.tzinfo is None:
        subject.consent_at = subject.consent_at.replace(tzinfo=utcnow().tzinfo)
    subject.consent_by = consent.by


def create_subject(db: Session, data: SubjectCreate, *, actor: str, registered_by: int | None = None) -> Subject:
    """Register a subject; ``registered_by`` (the user) may read its notes and change it."""
    _check_code_free(db, data.code)
    subject = Subject(
        code=data.code,
        age=data.age,
        sex=data.sex,
        handedness=data.handedness,
        notes=data.notes,
        registered_by=registered_by,
    )
    if data.consent is not None:
        _apply_consent(subject, data.consent)
    db.add(subject)
    db.flush()
    audit.record(
        db, actor=actor, action="subject.create", entity="subject", entity_id=subject.id, after=_snapshot(subject)
    )
    return subject


def update_subject(db: Session, subject_id: int, data: SubjectUpdate, *, actor: str) -> Subject:
    subject = get_subject(db, subject_id)
    before = _snapshot(subject)
    fields = data.model_fields_set
    if "code" in fields and data.code is not None and data.code != subject.code:
        _check_code_free(db, data.code, except_id=subject.id)
        subject.code = data.code
    for name in ("age", "sex", "handedness"):
        if name in fields:
            setattr(subject, name, getattr(data, name))
    if "notes" in fields and data.notes is not None:
        subject.notes = data.notes
    if "consent" in fields and data.consent is not None:
        _apply_consent(subject, data.consent)
    after = _snapshot(subject)
    if after != before:
        db.flush()
        audit.record(
            db, actor=actor, action="subject.update", entity="subject", entity_id=subject.id, before=before, after=after
        )
    return subject


def discard_unused(db: Session, subject_ids: list[int], *, used: set[int], actor: str) -> int:
    """Delete the subjects of a discarded import that no session uses (``used``: those some session uses)."""
    n = 0
    for subject_id in subject_ids:
        if subject_id in used:
            continue
        subject = db.get(Subject, subject_id)
        if subject is None:
            continue
        before = _snapshot(subject)
        db.delete(subject)
        n += 1
        audit.record(db, actor=actor, action="subject.delete", entity="subject", entity_id=subject_id, before=before)
    db.flush()
    return n
