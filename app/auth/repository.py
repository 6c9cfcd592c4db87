"""Queries of access control: an entity's experiment and the caller's role on it, in one statement."""

from __future__ import annotations

from sqlalchemy import and_, bindparam, select
from sqlalchemy.orm import Session

from app.experiments.models import Experiment, ExperimentMember
from app.sessions.models import ExperimentSession, Trial
from app.subjects.models import Subject


def _member(experiment_id_column):
    return and_(ExperimentMember.experiment_id == experiment_id_column, ExperimentMember.user_id == bindparam("uid"))


_EXPERIMENT = (
    select(Experiment.id, ExperimentMember.role)
    .outerjoin(ExperimentMember, _member(Experiment.id))
    .where(Experiment.id == bindparam("id"))
)
_SESSION = (
    select(ExperimentSession.experiment_id, ExperimentMember.role)
    .outerjoin(ExperimentMember, _member(ExperimentSession.experiment_id))
    .where(ExperimentSession.id == bindparam("id"))
)
_TRIAL = (
    select(ExperimentSession.experiment_id, ExperimentMember.role, Trial.session_id)
    .join(ExperimentSession, ExperimentSession.id == Trial.session_id)
    .outerjoin(ExperimentMember, _member(ExperimentSession.experiment_id))
    .where(Trial.id == bindparam("id"))
)


def experiment_role(db: Session, experiment_id: int, user_id: int) -> tuple[int, str | None] | None:
    """(experiment id, the user's role or None) if the experiment exists."""
    row = db.execute(_EXPERIMENT, {"id": experiment_id, "uid": user_id}).first()
    return None if row is None else (row[0], row[1])


def session_role(db: Session, session_id: int, user_id: int) -> tuple[int, str | None] | None:
    """(experiment id, the user's role or None) of a session, if it exists."""
    row = db.execute(_SESSION, {"id": session_id, "uid": user_id}).first()
    return None if row is None else (row[0], row[1])


def trial_role(db: Session, trial_id: int, user_id: int) -> tuple[int, str | None, int] | None:
    """(experiment id, the user's role or None, session id) of a trial, if it exists."""
    row = db.execute(_TRIAL, {"id": trial_id, "uid": user_id}).first()
    return None if row is None else (row[0], row[1], row[2])


def subject_connection(db: Session, subject_id: int, user_id: int) -> tuple[int | None, list[str]] | None:
    """(who registered the subject, the user's roles on the experiments the subject takes part in)."""
    registered_by = db.execute(select(Subject.registered_by).where(Subject.id == subject_id)).first()
    if registered_by is None:
        return None
    roles = db.scalars(
        select(ExperimentMember.role)
        .join(ExperimentSession, ExperimentSession.experiment_id == ExperimentMember.experiment_id)
        .where(ExperimentSession.subject_id == subject_id, ExperimentMember.user_id == user_id)
    ).all()
    return registered_by[0], list(roles)


def readable_subjects(db: Session, user_id: int) -> set[int]:
    """Ids of the subjects whose notes ``user_id`` may read (registered by them, or in one of their experiments)."""
    own = set(db.scalars(select(Subject.id).where(Subject.registered_by == user_id)))
    via = set(
        db.scalars(
            select(ExperimentSession.subject_id)
            .join(ExperimentMember, ExperimentMember.experiment_id == ExperimentSession.experiment_id)
            .where(ExperimentMember.user_id == user_id)
        )
    )
    return own | via
