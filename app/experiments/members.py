"""Members of an experiment: who may see it (viewer), run its sessions (experimenter), change
it and its members (owner). An experiment keeps at least one owner once it has one."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.audit import service as audit
from app.db import utcnow
from app.errors import Conflict, Invalid, NotFound
from app.experiments import repository as repo
from app.experiments.models import MEMBER_ROLES, ExperimentMember
from app.experiments.schemas import MemberPublic

#: Roles by strength: a route that needs ``experimenter`` admits owners too.
RANK = {role: n for n, role in enumerate(MEMBER_ROLES)}


def at_least(role: str | None, minimum: str) -> bool:
    """Whether ``role`` (``admin`` or a member role; None: no member) allows what ``minimum`` allows."""
    if role == "admin":
        return True
    return role is not None and RANK[role] >= RANK[minimum]


def role_of(db: Session, experiment_id: int, user_id: int) -> str | None:
    return repo.member_role(db, experiment_id, user_id)


def list_members(db: Session, experiment_id: int) -> list[MemberPublic]:
    return [
        MemberPublic(user_id=m.user_id, username=name, role=m.role, added_at=m.added_at, added_by=m.added_by)
        for m, name in repo.list_members(db, experiment_id)
    ]


def add(db: Session, experiment_id: int, user_id: int, role: str, *, actor: str) -> ExperimentMember:
    """Make ``user_id`` a member with ``role`` (or change their role); audited."""
    if role not in RANK:
        raise Invalid("role", f"must be one of {', '.join(MEMBER_ROLES)}")
    member = repo.get_member(db, experiment_id, user_id)
    before = None if member is None else {"role": member.role}
    if member is None:
        member = ExperimentMember(
            experiment_id=experiment_id, user_id=user_id, role=role, added_at=utcnow(), added_by=actor
        )
        db.add(member)
    elif member.role == role:
        return member
    else:
        _keep_an_owner(db, member, role)
        member.role = role
    db.flush()
    audit.record(
        db,
        actor=actor,
        action="experiment.member",
        entity="experiment",
        entity_id=experiment_id,
        before=None if before is None else {"user_id": user_id, **before},
        after={"user_id": user_id, "role": role},
    )
    return member


def add_by_username(db: Session, experiment_id: int, username: str, role: str, *, actor: str) -> MemberPublic:
    """`add` for a user named by username (case-insensitive); 404 for no such active user."""
    found = repo.user_by_username(db, username.strip().lower())
    if found is None or not found[1]:
        raise NotFound(f"no active user named {username!r}", field="username")
    member = add(db, experiment_id, found[0], role, actor=actor)
    return MemberPublic(
        user_id=member.user_id,
        username=username.strip().lower(),
        role=member.role,
        added_at=member.added_at,
        added_by=member.added_by,
    )


def change_role(db: Session, experiment_id: int, user_id: int, role: str, *, actor: str) -> MemberPublic:
    if repo.get_member(db, experiment_id, user_id) is None:
        raise NotFound(f"user {user_id} is not a member of experiment {experiment_id}")
    add(db, experiment_id, user_id, role, actor=actor)
    return next(m for m in list_members(db, experiment_id) if m.user_id == user_id)


def remove(db: Session, experiment_id: int, user_id: int, *, actor: str) -> None:
    member = repo.get_member(db, experiment_id, user_id)
    if member is None:
        raise NotFound(f"user {user_id} is not a member of experiment {experiment_id}")
    _keep_an_owner(db, member, None)
    before = {"user_id": user_id, "role": member.role}
    db.delete(member)
    db.flush()
    audit.record(
        db, actor=actor, action="experiment.member", entity="experiment", entity_id=experiment_id, before=before
    )


def _keep_an_owner(db: Session, member: ExperimentMember, new_role: str | None) -> None:
    if member.role == "owner" and new_role != "owner" and repo.count_owners(db, member.experiment_id) <= 1:
        raise Conflict("an experiment keeps at least one owner: make someone else owner first", field="role")
