"""Queries of experiments."""

from __future__ import annotations

from sqlalchemy import bindparam, column, func, select, table
from sqlalchemy.orm import Session

from app.experiments.models import IMPORTING, Experiment, ExperimentMember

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
    return db.scalars(select(Experiment).where(Experiment.name == name, Experiment.status != IMPORTING)).first()


def list_all(db: Session) -> list[Experiment]:
    return list(db.scalars(select(Experiment).where(Experiment.status != IMPORTING).order_by(Experiment.id)))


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


# --- members ---------------------------------------------------------------------------

_users = table("users", column("id"), column("username"), column("active"))


def member_role(db: Session, experiment_id: int, user_id: int) -> str | None:
    return db.scalar(
        select(ExperimentMember.role).where(
            ExperimentMember.experiment_id == experiment_id, ExperimentMember.user_id == user_id
        )
    )


def get_member(db: Session, experiment_id: int, user_id: int) -> ExperimentMember | None:
    return db.get(ExperimentMember, (experiment_id, user_id))


def list_members(db: Session, experiment_id: int) -> list[tuple[ExperimentMember, str]]:
    """The experiment's members with their usernames, owners first."""
    order = {"owner": 0, "experimenter": 1, "viewer": 2}
    rows = db.execute(
        select(ExperimentMember, _users.c.username)
        .join(_users, _users.c.id == ExperimentMember.user_id)
        .where(ExperimentMember.experiment_id == experiment_id)
    ).all()
    return sorted(((m, name) for m, name in rows), key=lambda r: (order.get(r[0].role, 9), r[1]))


def count_owners(db: Session, experiment_id: int) -> int:
    return (
        db.scalar(
            select(func.count()).where(
                ExperimentMember.experiment_id == experiment_id, ExperimentMember.role == "owner"
            )
        )
        or 0
    )


def user_by_username(db: Session, username: str) -> tuple[int, bool] | None:
    """(id, active) of the user with this (lower-cased) username."""
    row = db.execute(select(_users.c.id, _users.c.active).where(_users.c.username == username)).first()
    return None if row is None else (row[0], bool(row[1]))


def list_for_user(db: Session, user_id: int) -> list[tuple[Experiment, str]]:
    """The experiments ``user_id`` is a member of, with the role, in id order."""
    rows = db.execute(
        select(Experiment, ExperimentMember.role)
        .join(ExperimentMember, ExperimentMember.experiment_id == Experiment.id)
        .where(ExperimentMember.user_id == user_id)
        .order_by(Experiment.id)
    ).all()
    return [(e, role) for e, role in rows]


def roles_of_user(db: Session, user_id: int, experiment_ids: list[int]) -> dict[int, str]:
    if not experiment_ids:
        return {}
    rows = db.execute(
        select(ExperimentMember.experiment_id, ExperimentMember.role).where(
            ExperimentMember.user_id == user_id, ExperimentMember.experiment_id.in_(experiment_ids)
        )
    )
    return {eid: role for eid, role in rows}
