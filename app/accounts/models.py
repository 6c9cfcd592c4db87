"""Tables of the accounts domain: users, login sessions, API tokens and login failures."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import Boolean, CheckConstraint, ForeignKey, Index, String
from sqlalchemy.orm import Mapped, mapped_column, relationship

from app.db import Base, UTCDateTime, utcnow

ROLES = ("admin", "experimenter")


class User(Base):
    """A person who signs in: an experimenter, or an admin who also manages accounts."""

    __tablename__ = "users"
    __table_args__ = (CheckConstraint("role IN ('admin', 'experimenter')", name="role"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(20))
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)


class LoginSession(Base):
    """A browser sign-in; only the SHA-256 of the cookie's token is stored."""

    __tablename__ = "login_sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    last_seen_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    user_agent: Mapped[str | None] = mapped_column(String(300))

    user: Mapped[User] = relationship(lazy="raise")


class ApiToken(Base):
    """A personal token for scripts (``Authorization: Bearer``); stored as its SHA-256."""

    __tablename__ = "api_tokens"
    __table_args__ = (CheckConstraint("scope IN ('read', 'write')", name="scope"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    # The first characters of the plaintext, so a user can tell tokens apart in a list.
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    last_used_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    # Optional end of validity; none: until revoked.
    expires_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    # "write" (everything its user may do) or "read" (GET and HEAD only).
    scope: Mapped[str] = mapped_column(String(10), default="write", server_default="write")

    user: Mapped[User] = relationship(lazy="raise")


class LoginFailure(Base):
    """One counted sign-in event: a failed login (keyed ``user-ip:<name>|<addr>`` and
    ``ip:<addr>``), a successful one (``ok-user:<name>``, ``ok-ip:<addr>``) or a wrong
    pairing code (``pair-ip:<addr>``, ``pair-all``).

    Kept in the database rather than in memory so that every uvicorn worker counts the
    same events; rows older than the window are pruned as new ones arrive.
    """

    __tablename__ = "login_failures"
    __table_args__ = (Index("ix_login_failures_key_at", "key", "at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(String(200))
    at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
