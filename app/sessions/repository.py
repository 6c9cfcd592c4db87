"""Queries of sessions and trials."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.responses.models import Response
from app.sessions.models import ExperimentSession, Trial


def get_session(db: Session, session_id: int, *, for_update: bool = False) -> ExperimentSession | None:
    stmt = select(ExperimentSession).where(ExperimentSession.id == session_id)
    if for_update:
        stmt = stmt.with_for_update()
    return db.scalars(stmt).first()


def find_session(db: Session, experiment_id: int, subject_id: int) -> ExperimentSession | None:
    return db.scalars(
        select(ExperimentSession).where(
            ExperimentSession.experiment_id == experiment_id, ExperimentSession.subject_id == subject_id
        )
    ).first()


def count_sessions(db: Session, experiment_id: int) -> int:
    return db.scalar(select(func.count()).where(ExperimentSession.experiment_id == experiment_id)) or 0


def list_sessions(db: Session, experiment_id: int) -> list[ExperimentSession]:
    return list(
        db.scalars(select(ExperimentSession).where(ExperimentSession.experiment_id == experiment_id).order_by(ExperimentSession.subject_index))
    )


def get_trial(db: Session, trial_id: int, *, for_update: bool = False) -> Trial | None:
    stmt = select(Trial).where(Trial.id == trial_id)
    if for_update:
        stmt = stmt.with_for_update()
    return db.scalars(stmt).first()


def trials_of(db: Session, session_id: int) -> list[Trial]:
    return list(db.scalars(select(Trial).where(Trial.session_id == session_id).order_by(Trial.slot, Trial.attempt)))


def latest_attempt(db: Session, session_id: int, slot: int) -> Trial | None:
    return db.scalars(
        select(Trial).where(Trial.session_id == session_id, Trial.slot == slot).order_by(Trial.attempt.desc()).limit(1)
    ).first()


def running_trials(db: Session) -> list[Trial]:
    return list(db.scalars(select(Trial).where(Trial.state == "running")))


def responses_of_trial(db: Session, trial_id: int) -> list[Response]:
    return list(
        db.scalars(
            select(Response).where(Response.trial_id == trial_id, Response.retracted_at.is_(None)).order_by(Response.id)
        )
    )


def responses_of_session(db: Session, session_id: int) -> list[Response]:
    return list(db.scalars(select(Response).where(Response.session_id == session_id).order_by(Response.id)))
