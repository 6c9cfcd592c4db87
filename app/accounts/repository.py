"""Queries of the accounts domain."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence

from sqlalchemy import bindparam, delete, func, select, update
from sqlalchemy.orm import Session

from app.accounts.models import ApiToken, LoginFailure, LoginSession, User


def get_user(db: Session, user_id: int) -> User | None:
    return db.get(User, user_id)


def get_user_by_username(db: Session, username: str) -> User | None:
    return db.scalar(select(User).where(User.username == username))


def list_users(db: Session) -> Sequence[User]:
    return db.scalars(select(User).order_by(User.username)).all()


def get_login_session(db: Session, token_hash: str) -> tuple[LoginSession, User] | None:
    row = db.execute(
        select(LoginSession, User)
        .join(User, User.id == LoginSession.user_id)
        .where(LoginSession.token_hash == token_hash)
    ).first()
    return None if row is None else (row[0], row[1])


def delete_expired_login_sessions(db: Session, user_id: int, now: dt.datetime) -> None:
    db.execute(delete(LoginSession).where(LoginSession.user_id == user_id, LoginSession.expires_at <= now))


def touch_login_session(db: Session, login_session_id: int, now: dt.datetime) -> None:
    db.execute(update(LoginSession).where(LoginSession.id == login_session_id).values(last_seen_at=now))


_TOKEN_BY_HASH = (
    select(ApiToken, User).join(User, User.id == ApiToken.user_id).where(ApiToken.token_hash == bindparam("h"))
)


def get_api_token(db: Session, token_hash: str) -> tuple[ApiToken, User] | None:
    row = db.execute(_TOKEN_BY_HASH, {"h": token_hash}).first()
    return None if row is None else (row[0], row[1])


def get_api_token_of_user(db: Session, user_id: int, token_id: int) -> ApiToken | None:
    return db.scalar(select(ApiToken).where(ApiToken.id == token_id, ApiToken.user_id == user_id))


def list_api_tokens(db: Session, user_id: int) -> Sequence[ApiToken]:
    return db.scalars(
        select(ApiToken).where(ApiToken.user_id == user_id).order_by(ApiToken.created_at, ApiToken.id)
    ).all()


def touch_api_token(db: Session, token_id: int, now: dt.datetime) -> None:
    db.execute(update(ApiToken).where(ApiToken.id == token_id).values(last_used_at=now))


def failure_times(db: Session, key: str, since: dt.datetime) -> Sequence[dt.datetime]:
    """When ``key`` failed since ``since``, oldest first."""
    return db.scalars(
        select(LoginFailure.at).where(LoginFailure.key == key, LoginFailure.at > since).order_by(LoginFailure.at)
    ).all()


def count_failures(db: Session, key: str, since: dt.datetime) -> int:
    return (
        db.scalar(
            select(func.count()).select_from(LoginFailure).where(LoginFailure.key == key, LoginFailure.at > since)
        )
        or 0
    )


def add_failures(db: Session, keys: Sequence[str], at: dt.datetime) -> None:
    db.add_all([LoginFailure(key=key, at=at) for key in keys])


def delete_failures_before(db: Session, before: dt.datetime) -> None:
    db.execute(delete(LoginFailure).where(LoginFailure.at <= before))


def delete_failures_for(db: Session, key: str) -> None:
    db.execute(delete(LoginFailure).where(LoginFailure.key == key))


def list_login_sessions(db: Session, user_id: int, now: dt.datetime) -> Sequence[LoginSession]:
    """The user's unexpired login sessions, newest first."""
    return db.scalars(
        select(LoginSession)
        .where(LoginSession.user_id == user_id, LoginSession.expires_at > now)
        .order_by(LoginSession.created_at.desc(), LoginSession.id.desc())
    ).all()


def get_login_session_of_user(db: Session, user_id: int, login_session_id: int) -> LoginSession | None:
    return db.scalar(select(LoginSession).where(LoginSession.id == login_session_id, LoginSession.user_id == user_id))


def delete_login_sessions_of(db: Session, user_id: int, *, keep_id: int | None = None) -> int:
    """End every login session of the user (but ``keep_id``); returns how many ended."""
    stmt = delete(LoginSession).where(LoginSession.user_id == user_id)
    if keep_id is not None:
        stmt = stmt.where(LoginSession.id != keep_id)
    return db.execute(stmt).rowcount or 0


def revoke_tokens_of(db: Session, user_id: int, now: dt.datetime) -> int:
    """Revoke every live API token of the user; returns how many."""
    return (
        db.execute(
            update(ApiToken).where(ApiToken.user_id == user_id, ApiToken.revoked_at.is_(None)).values(revoked_at=now)
        ).rowcount
        or 0
    )
