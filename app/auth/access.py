"""Who may see and do what (docs/access.md): the caller's role on the experiment a route names.

Every experiment-scoped route declares the role it needs with one of the dependencies
below (``experiment: ExperimentViewer``, ``trial: TrialExperimenter``, ...), so who may call
a route is on the route. The dependency looks up the entity's experiment and the
caller's membership in one statement, in a short read transaction of its own: it holds
no pooled connection into the handler and never opens the request's write transaction
(on SQLite that would take the writers' turn before the handler runs). It yields a
`Grant`; the handler works with the ids in it. Someone who is not a member gets 404, as
for an entity that does not exist; a member whose role is too weak gets 403.
"""

# No ``from __future__ import annotations`` here: the dependencies made below annotate
# their principal with a variable (the API's or the pages' kind), which FastAPI must see
# evaluated.
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.accounts.principal import Principal
from app.auth import repository as repo
from app.auth.deps import CurrentPrincipal, PageUser
from app.db import Database
from app.deps import EntityId
from app.errors import Forbidden, NotFound
from app.experiments.members import at_least

__all__ = [
    "ExperimentExperimenter",
    "ExperimentOwner",
    "ExperimentViewer",
    "Grant",
    "PageExperimentExperimenter",
    "PageExperimentOwner",
    "PageExperimentViewer",
    "PageSessionExperimenter",
    "PageSessionViewer",
    "SessionExperimenter",
    "SessionViewer",
    "TrialExperimenter",
    "TrialViewer",
    "can_read_subject_notes",
    "can_write_subject",
    "experiment_grant",
    "readable_subject_ids",
]


@dataclass(frozen=True)
class Grant:
    """What the caller may do on one experiment, and the ids the route's path named.

    ``role`` is ``admin`` for an admin, else the caller's member role (at least the one
    the route asked for).
    """

    experiment_id: int
    role: str
    session_id: int | None = None
    trial_id: int | None = None

    @property
    def can_run(self) -> bool:
        return at_least(self.role, "experimenter")

    @property
    def is_owner(self) -> bool:
        return at_least(self.role, "owner")


def _decide(principal: Principal, what: str, found: tuple | None, minimum: str) -> str:
    if found is None:
        raise NotFound(f"{what} not found")
    role = "admin" if principal.is_admin else found[1]
    if role is None:
        raise NotFound(f"{what} not found")  # not a member: as if it did not exist
    if not at_least(role, minimum):
        raise Forbidden(f"your role on experiment {found[0]} is {role}; this needs {minimum}")
    return role


def _user_id(principal: Principal) -> int:
    assert principal.user is not None
    return principal.user.id


def experiment_grant(db: Session, principal: Principal, experiment_id: int, minimum: str) -> Grant:
    """The caller's grant on an experiment, or NotFound / Forbidden (also for handlers: a ``compare``)."""
    found = repo.experiment_role(db, experiment_id, _user_id(principal))
    return Grant(experiment_id, _decide(principal, f"experiment {experiment_id}", found, minimum))


def session_grant(db: Session, principal: Principal, session_id: int, minimum: str) -> Grant:
    found = repo.session_role(db, session_id, _user_id(principal))
    role = _decide(principal, f"session {session_id}", found, minimum)
    assert found is not None
    return Grant(found[0], role, session_id=session_id)


def trial_grant(db: Session, principal: Principal, trial_id: int, minimum: str) -> Grant:
    found = repo.trial_role(db, trial_id, _user_id(principal))
    role = _decide(principal, f"trial {trial_id}", found, minimum)
    assert found is not None
    return Grant(found[0], role, session_id=found[2], trial_id=trial_id)


def _read(request: Request):
    database: Database = request.app.state.database
    return database.unit_of_work(write=False)


def _experiment_dep(minimum: str, principal_type) -> Callable[..., Grant]:
    def dependency(request: Request, experiment_id: EntityId, principal: principal_type) -> Grant:
        with _read(request) as db:
            return experiment_grant(db, principal, experiment_id, minimum)

    return dependency


def _session_dep(minimum: str, principal_type) -> Callable[..., Grant]:
    def dependency(request: Request, session_id: EntityId, principal: principal_type) -> Grant:
        with _read(request) as db:
            return session_grant(db, principal, session_id, minimum)

    return dependency


def _trial_dep(minimum: str, principal_type) -> Callable[..., Grant]:
    def dependency(request: Request, trial_id: EntityId, principal: principal_type) -> Grant:
        with _read(request) as db:
            return trial_grant(db, principal, trial_id, minimum)

    return dependency


def experiment_for(minimum: str, *, page: bool = False) -> Callable[..., Grant]:
    """A dependency: the caller's `Grant` on the path's ``experiment_id``, at least ``minimum``."""
    return _experiment_dep(minimum, PageUser if page else CurrentPrincipal)


def session_for(minimum: str, *, page: bool = False) -> Callable[..., Grant]:
    """A dependency: the caller's `Grant` on the experiment of the path's ``session_id``."""
    return _session_dep(minimum, PageUser if page else CurrentPrincipal)


def trial_for(minimum: str) -> Callable[..., Grant]:
    """A dependency: the caller's `Grant` on the experiment of the path's ``trial_id``."""
    return _trial_dep(minimum, CurrentPrincipal)


# The JSON API (401 for no credentials) ...
ExperimentViewer = Annotated[Grant, Depends(experiment_for("viewer"))]
ExperimentExperimenter = Annotated[Grant, Depends(experiment_for("experimenter"))]
ExperimentOwner = Annotated[Grant, Depends(experiment_for("owner"))]
SessionViewer = Annotated[Grant, Depends(session_for("viewer"))]
SessionExperimenter = Annotated[Grant, Depends(session_for("experimenter"))]
TrialViewer = Annotated[Grant, Depends(trial_for("viewer"))]
TrialExperimenter = Annotated[Grant, Depends(trial_for("experimenter"))]
# ... and the pages (the login page for no credentials, errors as HTML).
PageExperimentViewer = Annotated[Grant, Depends(experiment_for("viewer", page=True))]
PageExperimentExperimenter = Annotated[Grant, Depends(experiment_for("experimenter", page=True))]
PageExperimentOwner = Annotated[Grant, Depends(experiment_for("owner", page=True))]
PageSessionViewer = Annotated[Grant, Depends(session_for("viewer", page=True))]
PageSessionExperimenter = Annotated[Grant, Depends(session_for("experimenter", page=True))]


# --- subjects: a lab-wide register, their records restricted -------------------------------


def can_read_subject_notes(db: Session, principal: Principal, subject_id: int) -> bool:
    """Admins, who registered the subject, and any member of an experiment the subject takes part in."""
    if principal.is_admin:
        return True
    found = repo.subject_connection(db, subject_id, _user_id(principal))
    if found is None:
        raise NotFound(f"subject {subject_id} not found")
    registered_by, roles = found
    return registered_by == _user_id(principal) or bool(roles)


def can_write_subject(db: Session, principal: Principal, subject_id: int) -> bool:
    """Admins, who registered the subject, and experimenters or owners of its experiments."""
    if principal.is_admin:
        return True
    found = repo.subject_connection(db, subject_id, _user_id(principal))
    if found is None:
        raise NotFound(f"subject {subject_id} not found")
    registered_by, roles = found
    return registered_by == _user_id(principal) or any(at_least(r, "experimenter") for r in roles)


def readable_subject_ids(db: Session, principal: Principal) -> set[int] | None:
    """The subjects whose notes the caller may read; None: all of them (an admin)."""
    if principal.is_admin:
        return None
    return repo.readable_subjects(db, _user_id(principal))
