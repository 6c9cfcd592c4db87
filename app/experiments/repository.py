"""Queries of experiments."""

from __future__ import annotations

from sqlalchemy import bindparam, func, select
from sqlalchemy.orm import Session

from app.experiments.models import Experiment
from app.sessions.models import ExperimentSession


def get(db: Session, experiment_id: int, *, for_update: bool = False) -> Experiment | None:
    stmt = select(Experiment).where(Experiment.id == experiment_id)
    if for_update:
        stmt = stmt.with_for_update()
    return db.scalars(stmt).first()


_PROTOCOL_SHA256 = select(Experiment.protocol_sha256).where(Experiment.id == bindparam("id"))


def protocol_sha256(db: Session, experiment_id: int) -> str | None:
    return db.scalar(_PROTOCOL_SHA256, {"id": experiment_id})


def get_by_name(db: Session, name: str) -> Experiment | None:
    return db.scalars(select(Experiment).where(Experiment.name == name)).first()


def list_all(db: Session) -> list[Experiment]:
    return list(db.scalars(select(Experiment).order_by(Experiment.id)))


def session_counts(db: Session, experiment_ids: list[int]) -> dict[int, tuple[int, int]]:
    """``{experiment_id: (sessions, completed sessions)}``."""
    if not experiment_ids:
        return {}
    rows = db.execute(
        select(
            ExperimentSession.experiment_id,
            func.count(),
            func.count().filter(ExperimentSession.status == "complete"),
        )
        .where(ExperimentSession.experiment_id.in_(experiment_ids))
        .group_by(ExperimentSession.experiment_id)
    ).all()
    return {row[0]: (row[1], row[2]) for row in rows}
