"""Account rules: users, login with rate limiting, server-side sessions, API tokens, principals.

Functions take the caller's session and never commit (the request dependency or the
CLI's ``unit_of_work`` does); they raise the typed errors of ``app.errors``.
"""

from __future__ import annotations

import datetime as dt
import math
import secrets
from collections.abc import Sequence

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.accounts import repository, security
from app.accounts.models import ROLES, ApiToken, LoginSession, User
from app.accounts.principal import Principal
from app.audit.service import record
from app.config import Settings, get_settings
from app.db import utcnow
from app.errors import Conflict, Invalid, NotFound, TooManyRequests, Unauthorized
from app.validation import printable

__all__ = [
    "Principal",
    "authenticate",
    "create_api_token",
    "create_user",
    "end_login_session",
    "ensure_demo_user",
    "issue_api_token",
    "list_api_tokens",
    "list_users",
    "revoke_api_token",
    "start_login_session",
]

INVALID_CREDENTIALS = "invalid username or password"
INVALID_TOKEN = "invalid or revoked API token"
# last_seen_at / last_used_at are only rewritten when this stale, so a busy page does not
# turn every read into a write.
TOUCH_INTERVAL = dt.timedelta(seconds=60)
USER_AGENT_MAX = 300


def _user_snapshot(user: User) -> dict:
    return {"username": user.username, "role": user.role, "active": user.active}


# --- users -------------------------------------------------------------------------


def validate_username(username: str) -> str:
    """Normalise ``username`` (stripped, lower-cased) or raise Invalid naming the rule."""
    name = username.strip()
    if not security.username_is_valid(name):
        raise Invalid("username", security.USERNAME_RULE)
    return security.normalize_username(name)


def validate_password(password: str) -> None:
    rule = security.password_policy_violation(password)
    if rule is not None:
        raise Invalid("password", rule)


def create_user(db: Session, username: str, password: str, role: str, actor: str = "cli") -> User:
    """Create an active account; Conflict if the (case-insensitive) username is taken."""
    name = validate_username(username)
    validate_password(password)
    if role not in ROLES:
        raise Invalid("role", f"must be one of {', '.join(ROLES)}")
    if repository.get_user_by_username(db, name) is not None:
        raise Conflict("username already exists", field="username")
    user = User(
        username=name, password_hash=security.hash_password(password), role=role, active=True, created_at=utcnow()
    )
    try:
        # A savepoint, so losing a race on the unique index leaves the transaction usable.
        with db.begin_nested():
            db.add(user)
    except IntegrityError:
        raise Conflict("username already exists", field="username") from None
    record(db, actor=actor, action="user.create", entity="user", entity_id=user.id, after=_user_snapshot(user))
    return user


def list_users(db: Session) -> Sequence[User]:
    return repository.list_users(db)


def ensure_demo_user(db: Session, username: str = "experimenter") -> tuple[User, str | None]:
    """Idempotent demo seed: an experimenter with a random password, returned only once."""
    existing = repository.get_user_by_username(db, validate_username(username))
    if existing is not None:
        return existing, None
    password = secrets.token_urlsafe(12)
    return create_user(db, username, password, "experimenter", actor="system"), password


# --- login -------------------------------------------------------------------------


def _failure_keys(username: str, client_ip: str | None) -> list[str]:
    keys = [f"user:{username}"]
    if client_ip:
        keys.append(f"ip:{client_ip}")
    return keys


def _retry_after(db: Session, keys: Sequence[str], settings: Settings, now: dt.datetime) -> int | None:
    """Seconds until an attempt is allowed again, or None if none of ``keys`` is over the limit."""
    window = dt.timedelta(seconds=settings.login_window_seconds)
    waits: list[float] = []
    for key in keys:
        times = repository.failure_times(db, key, now - window)
        if len(times) >= settings.login_max_failures:
            # Allowed again once enough of the oldest failures have left the window.
            freed_at = times[len(times) - settings.login_max_failures] + window
            waits.append((freed_at - now).total_seconds())
    if not waits:
        return None
    return max(1, math.ceil(max(waits)))


def authenticate(
    db: Session, username: str, password: str, client_ip: str | None, *, settings: Settings | None = None
) -> User:
    """Check a username and password.

    Raises TooManyRequests when the username or the client IP already has
    ``login_max_failures`` failures in the window (without checking the password), and
    Unauthorized for any mismatch. Failures are written to ``login_failures``; the
    caller must commit them even though it answers 401 (see ``deps.get_login_db``).
    """
    settings = settings or get_settings()
    now = utcnow()
    name = security.normalize_username(username.strip())
    keys = _failure_keys(name, client_ip)
    retry_after = _retry_after(db, keys, settings, now)
    if retry_after is not None:
        raise TooManyRequests("too many failed logins; try again later", retry_after=retry_after)

    user = repository.get_user_by_username(db, name)
    if user is None:
        # Same argon2 work as for a real account, so response time does not reveal which names exist.
        security.verify_password(security.dummy_hash(), password)
        ok = False
    else:
        ok = security.verify_password(user.password_hash, password) and user.active

    if not ok:
        repository.delete_failures_before(db, now - dt.timedelta(seconds=settings.login_window_seconds))
        repository.add_failures(db, keys, now)
        db.flush()
        if user is not None:
            record(
                db,
                actor=user.username,
                action="login.fail",
                entity="user",
                entity_id=user.id,
                after={"client_ip": client_ip},
            )
        raise Unauthorized(INVALID_CREDENTIALS)

    assert user is not None
    if security.needs_rehash(user.password_hash):
        user.password_hash = security.hash_password(password)
        record(
            db,
            actor=user.username,
            action="user.password_rehash",
            entity="user",
            entity_id=user.id,
            note="argon2 parameters changed",
        )
    repository.delete_failures_for(db, keys[0])
    return user


def start_login_session(
    db: Session, user: User, user_agent: str | None, *, settings: Settings | None = None
) -> tuple[LoginSession, str]:
    """Open a server-side session; returns it and the plaintext token (for the cookie only)."""
    settings = settings or get_settings()
    now = utcnow()
    repository.delete_expired_login_sessions(db, user.id, now)
    token = security.new_session_token()
    login_session = LoginSession(
        token_hash=security.token_digest(token),
        user_id=user.id,
        created_at=now,
        expires_at=now + dt.timedelta(hours=settings.session_hours),
        last_seen_at=now,
        user_agent=printable(user_agent, USER_AGENT_MAX),
    )
    db.add(login_session)
    db.flush()
    record(
        db,
        actor=user.username,
        action="login",
        entity="login_session",
        entity_id=login_session.id,
        after={"user_id": user.id, "expires_at": login_session.expires_at, "user_agent": login_session.user_agent},
    )
    return login_session, token


def end_login_session(db: Session, token: str | None) -> bool:
    """Delete the session behind ``token`` (logout); False if there was none."""
    if not token:
        return False
    found = repository.get_login_session(db, security.token_digest(token))
    if found is None:
        return False
    login_session, user = found
    record(
        db,
        actor=user.username,
        action="logout",
        entity="login_session",
        entity_id=login_session.id,
        before={"user_id": user.id},
    )
    db.delete(login_session)
    db.flush()
    return True


# --- API tokens --------------------------------------------------------------------


def issue_api_token(db: Session, user: User, name: str = "cli", actor: str | None = None) -> tuple[ApiToken, str]:
    """Create a personal API token for ``user``; the plaintext is returned once, never stored."""
    if not 1 <= len(name) <= 100:
        raise Invalid("name", "must be 1 to 100 characters")
    plaintext = security.new_api_token()
    token = ApiToken(
        user_id=user.id,
        name=name,
        token_hash=security.token_digest(plaintext),
        prefix=plaintext[: security.TOKEN_DISPLAY_CHARS],
        created_at=utcnow(),
    )
    db.add(token)
    db.flush()
    record(
        db,
        actor=actor or user.username,
        action="api_token.create",
        entity="api_token",
        entity_id=token.id,
        after={"user_id": user.id, "name": token.name, "prefix": token.prefix},
    )
    return token, plaintext


def create_api_token(db: Session, username: str, name: str = "cli", actor: str = "cli") -> tuple[ApiToken, str]:
    """CLI form of ``issue_api_token``: by username; NotFound if there is no such user."""
    user = repository.get_user_by_username(db, security.normalize_username(username.strip()))
    if user is None:
        raise NotFound(f"user {username!r} not found", field="username")
    if not user.active:
        raise Conflict("user is inactive", field="username")
    return issue_api_token(db, user, name, actor=actor)


def list_api_tokens(db: Session, user: User) -> Sequence[ApiToken]:
    return repository.list_api_tokens(db, user.id)


def revoke_api_token(db: Session, user: User, token_id: int, actor: str | None = None) -> ApiToken:
    """Revoke one of ``user``'s tokens (idempotent); NotFound for unknown or someone else's."""
    token = repository.get_api_token_of_user(db, user.id, token_id)
    if token is None:
        raise NotFound("token not found")
    if token.revoked_at is None:
        token.revoked_at = utcnow()
        db.flush()
        record(
            db,
            actor=actor or user.username,
            action="api_token.revoke",
            entity="api_token",
            entity_id=token.id,
            before={"revoked_at": None},
            after={"revoked_at": token.revoked_at},
        )
    return token
