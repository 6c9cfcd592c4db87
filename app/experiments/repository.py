"""Queries of experiments."""

from __future__ import annotations

from sqlalchemy import bindparam, column, func, select, table
from sqlalchemy.orm import Session

from app.experiments.models import Experiment

# The sessions table by name, for counting: the sessions package sits above this one (a
# session belongs to an experiment), so its model is not imported here.
_sessions = table("sessions", column("experiment_id"), column("status"))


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
            _sessions.c.experiment_id,
            func.count(),
            func.count().filter(_sessions.c.status == "complete"),
        )
        .where(_sessions.c.experiment_id.in_(experiment_ids))
        .group_by(_sessions.c.experiment_id)
    ).all()
    return {row[0]: (row[1], row[2]) for row in rows}
