"""Who is making a request: a signed-in user, a user's API token, or a paired subject tablet."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from app.accounts.models import User

PrincipalKind = Literal["user", "token", "subject"]
PrincipalRole = Literal["admin", "experimenter", "subject"]
Via = Literal["cookie", "bearer"]

# Kinds that act for a person account; a subject tablet is confined to its own session.
USER_KINDS = frozenset({"user", "token"})


@dataclass(frozen=True)
class Principal:
    """The authenticated caller.

    ``user`` is set for the ``user`` and ``token`` kinds; a ``subject`` principal (a paired
    tablet, with its own pairing table) carries ``subject_session_id`` instead.
    """

    kind: PrincipalKind
    role: PrincipalRole
    via: Via
    user: User | None = None
    login_session_id: int | None = None
    api_token_id: int | None = None
    subject_session_id: int | None = None
    # The username as resolved: still readable after the request's transaction rolled back
    # (which expires the ORM user), e.g. on an error page.
    username: str | None = None
    # The paired tablet behind a ``subject`` principal (app.tablet.models.TabletDevice).
    tablet_device_id: int | None = None
    # A read-only API token: GET and HEAD only (app.auth.deps.require_scoped_user).
    read_only: bool = False
    # Set when last_seen_at/last_used_at is stale enough to be worth a write.
    touch_due: bool = field(default=False, compare=False, repr=False)

    @property
    def is_user(self) -> bool:
        """True when the caller acts for an experimenter or admin account."""
        return self.kind in USER_KINDS and self.user is not None

    @property
    def is_admin(self) -> bool:
        return self.is_user and self.role == "admin"

    @property
    def actor(self) -> str:
        """The name written to the audit log for this caller's writes."""
        if self.username is not None:
            return self.username
        if self.user is not None:
            return self.user.username
        if self.subject_session_id is not None:
            return f"subject-session:{self.subject_session_id}"
        return self.kind
