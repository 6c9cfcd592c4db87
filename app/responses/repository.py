"""Queries of responses."""

from __future__ import annotations

from sqlalchemy import bindparam, insert, select
from sqlalchemy.dialects.postgresql import insert as postgresql_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from app.responses.models import Response

# Built once: the answer path runs it on every answer.
_OPEN_RESPONSES_OF_TRIAL = (
    select(Response)
    .where(Response.trial_id == bindparam("trial_id"), Response.retracted_at.is_(None))
    .order_by(Response.id)
)


_STANDING_IDS = (
    select(Response.id)
    .where(Response.trial_id == bindparam("trial_id"), Response.retracted_at.is_(None))
    .order_by(Response.id)
)


def standing_ids(db: Session, trial_id: int) -> list[int]:
    """The ids of the trial's standing answers, in order: a cheap check that they are unchanged."""
    return list(db.scalars(_STANDING_IDS, {"trial_id": trial_id}))


def responses_of_trial(db: Session, trial_id: int) -> list[Response]:
    return list(db.scalars(_OPEN_RESPONSES_OF_TRIAL, {"trial_id": trial_id}))


def responses_of_session(db: Session, session_id: int) -> list[Response]:
    return list(db.scalars(select(Response).where(Response.session_id == session_id).order_by(Response.id)))


def responses_of_trials(db: Session, trial_ids: list[int]) -> dict[int, list[Response]]:
    """The standing (not retracted) answers of several trials, by trial, in the order given."""
    out: dict[int, list[Response]] = {t: [] for t in trial_ids}
    if not trial_ids:
        return out
    stmt = (
        select(Response)
        .where(Response.trial_id.in_(trial_ids), Response.retracted_at.is_(None))
        .order_by(Response.trial_id, Response.id)
    )
    for response in db.scalars(stmt):
        out[response.trial_id].append(response)
    return out


def insert_response(db: Session, row: dict) -> int | None:
    """Insert one response row; its id, or None if its idempotency key is already stored
    in the session (PostgreSQL: another transaction stored it first, and this one waited)."""
    dialect = db.get_bind().dialect.name
    stmt = (postgresql_insert if dialect == "postgresql" else sqlite_insert)(Response).values(row)
    stmt = stmt.on_conflict_do_nothing(index_elements=["session_id", "idempotency_key"]).returning(Response.id)
    return db.execute(stmt).scalar()


def insert_responses(db: Session, rows: list[dict]) -> int:
    """Insert response rows in one statement."""
    if rows:
        db.execute(insert(Response), rows)
    return len(rows)
