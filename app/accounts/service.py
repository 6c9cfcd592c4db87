"""Account rules: users, login with rate limiting, server-side sessions, API tokens, principals.

Functions take the caller's session and never commit (the request dependency or the
CLI's ``unit_of_work`` does); they raise the typed errors of ``app.errors``.
"""

from __future__ import annotations

import datetime as dt
import math
import secrets
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.accounts import repository, security
from app.accounts.models import ROLES, ApiToken, LoginSession, User
from app.accounts.principal import Principal
from app.audit.service import record
from app.config import Settings, get_settings
from app.db import utcnow
from app.errors import Conflict, Invalid, NotFound, TooManyRequests, Unauthorized
from app.validation import NAME_RULE, name_problem, printable

__all__ = [
    "Principal",
    "PasswordCheck",
    "authenticate",
    "check_password",
    "record_sign_in",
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
    # argon2 before the first statement: a request's write turn begins with that statement
    password_hash = security.hash_password(password)
    if repository.get_user_by_username(db, name) is not None:
        raise Conflict("username already exists", field="username")
    user = User(username=name, password_hash=password_hash, role=role, active=True, created_at=utcnow())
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


def _keys(username: str, client_ip: str | None) -> dict[str, str]:
    address = client_ip or "unknown"
    return {
        "pair": f"user-ip:{username}|{address}",
        "address": f"ip:{address}",
        "ok_user": f"ok-user:{username}",
        "ok_address": f"ok-ip:{address}",
    }


def _delay_s(failures: int, free: int, settings: Settings) -> float:
    """How long after the last failure the next attempt may come: 0, then 1 s, 2 s, 4 s, ..."""
    if failures < free:
        return 0.0
    return float(min(2 ** min(failures - free, 30), settings.login_max_delay_seconds))


def _retry_after(db: Session, keys: dict[str, str], settings: Settings, now: dt.datetime) -> int | None:
    """Seconds until this (username, address) may try again, or None if it may now.

    A growing delay, never a lockout: each key's failures in the window set how long
    after its last failure the next attempt must wait. Successful sign-ins are counted
    too (a minute's worth per username and per address).
    """
    window = dt.timedelta(seconds=settings.login_window_seconds)
    waits: list[float] = []
    for key, free in (
        (keys["pair"], settings.login_max_failures),
        (keys["address"], settings.login_address_max_failures),
    ):
        times = repository.failure_times(db, key, now - window)
        delay = _delay_s(len(times), free, settings)
        if delay:
            waits.append((times[-1] + dt.timedelta(seconds=delay) - now).total_seconds())
    minute = dt.timedelta(seconds=60)
    for key in (keys["ok_user"], keys["ok_address"]):
        times = repository.failure_times(db, key, now - minute)
        if len(times) >= settings.login_max_successes_per_minute:
            waits.append((times[len(times) - settings.login_max_successes_per_minute] + minute - now).total_seconds())
    waits = [w for w in waits if w > 0]
    if not waits:
        return None
    return max(1, math.ceil(max(waits)))


@dataclass(frozen=True)
class PasswordCheck:
    """A sign-in's password check (`check_password`), to be recorded by `record_sign_in`."""

    username: str
    keys: dict[str, str]
    user_id: int | None
    ok: bool
    new_hash: str | None = None  # the password hashed again with today's argon2 parameters


def check_password(
    db: Session, username: str, password: str, client_ip: str | None, *, settings: Settings | None = None
) -> PasswordCheck:
    """The first part of a sign-in: the wait after failures, then the password's argon2 check.

    Only reads: call it in a read transaction of its own (``app.accounts.cookies``), so the
    argon2 work (tens of milliseconds of CPU) never runs inside a write turn. Raises
    TooManyRequests, without checking the password, while this (username, address) or
    this address must still wait after its failures (a delay that doubles with each
    failure, `_retry_after`), or after a minute's worth of successful sign-ins.
    """
    settings = settings or get_settings()
    now = utcnow()
    name = security.normalize_username(username.strip())
    keys = _keys(name, client_ip)
    retry_after = _retry_after(db, keys, settings, now)
    if retry_after is not None:
        raise TooManyRequests("too many sign-in attempts; try again later", retry_after=retry_after)
    user = repository.get_user_by_username(db, name)
    if user is None:
        # Same argon2 work as for a real account, so response time does not reveal which names exist.
        security.verify_password(security.dummy_hash(), password)
        return PasswordCheck(name, keys, None, False)
    ok = security.verify_password(user.password_hash, password) and user.active
    new_hash = security.hash_password(password) if ok and security.needs_rehash(user.password_hash) else None
    return PasswordCheck(name, keys, user.id, ok, new_hash)


def record_sign_in(
    db: Session, check: PasswordCheck, client_ip: str | None, *, settings: Settings | None = None
) -> User:
    """The second part of a sign-in, in the write transaction: record its outcome.

    Raises Unauthorized for any mismatch. Failures and successes are written to
    ``login_failures``; the caller must commit them even though it answers 401 (see
    ``deps.get_login_db``).
    """
    settings = settings or get_settings()
    now = utcnow()
    keys = check.keys
    user = None if check.user_id is None else db.get(User, check.user_id)
    repository.delete_failures_before(db, now - dt.timedelta(seconds=max(settings.login_window_seconds, 60)))
    if not check.ok or user is None:
        repository.add_failures(db, [keys["pair"], keys["address"]], now)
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
    if check.new_hash is not None:
        user.password_hash = check.new_hash
        record(
            db,
            actor=user.username,
            action="user.password_rehash",
            entity="user",
            entity_id=user.id,
            note="argon2 parameters changed",
        )
    repository.delete_failures_for(db, keys["pair"])
    repository.add_failures(db, [keys["ok_user"], keys["ok_address"]], now)
    return user


def authenticate(
    db: Session, username: str, password: str, client_ip: str | None, *, settings: Settings | None = None
) -> User:
    """Check a username and password and record the attempt, in one session (the CLI, tests).

    `check_password` then `record_sign_in`; a server request runs the check in a read
    transaction of its own first (``app.accounts.cookies.sign_in``).
    """
    check = check_password(db, username, password, client_ip, settings=settings)
    return record_sign_in(db, check, client_ip, settings=settings)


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


TOKEN_SCOPES = ("read", "write")
TOKEN_MAX_LIFETIME = dt.timedelta(days=3660)


def issue_api_token(
    db: Session,
    user: User,
    name: str = "cli",
    actor: str | None = None,
    *,
    scope: str = "write",
    expires_at: dt.datetime | None = None,
) -> tuple[ApiToken, str]:
    """Create a personal API token for ``user``; the plaintext is returned once, never stored.

    ``scope`` ``read`` allows GET and HEAD only; ``expires_at`` (optional, in the future,
    at most ten years on) ends it by itself.
    """
    if not 1 <= len(name) <= 100:
        raise Invalid("name", "must be 1 to 100 characters")
    if name_problem(name) is not None:
        raise Invalid("name", NAME_RULE)
    if scope not in TOKEN_SCOPES:
        raise Invalid("scope", "must be one of read, write")
    now = utcnow()
    if expires_at is not None:
        if expires_at.tzinfo is None:
            expires_at = expires_at.replace(tzinfo=dt.UTC)
        if expires_at <= now:
            raise Invalid("expires_at", "must be in the future")
        if expires_at > now + TOKEN_MAX_LIFETIME:
            raise Invalid("expires_at", "must be at most ten years away")
    plaintext = security.new_api_token()
    token = ApiToken(
        user_id=user.id,
        name=name,
        token_hash=security.token_digest(plaintext),
        prefix=plaintext[: security.TOKEN_DISPLAY_CHARS],
        created_at=now,
        scope=scope,
        expires_at=expires_at,
    )
    db.add(token)
    db.flush()
    record(
        db,
        actor=actor or user.username,
        action="api_token.create",
        entity="api_token",
        entity_id=token.id,
        after={
            "user_id": user.id,
            "name": token.name,
            "prefix": token.prefix,
            "scope": scope,
            "expires_at": expires_at,
        },
    )
    return token, plaintext


def create_api_token(
    db: Session,
    username: str,
    name: str = "cli",
    actor: str = "cli",
    *,
    scope: str = "write",
    expires_at: dt.datetime | None = None,
) -> tuple[ApiToken, str]:
    """CLI form of ``issue_api_token``: by username; NotFound if there is no such user."""
    user = _user_by_name(db, username)
    if not user.active:
        raise Conflict("user is inactive", field="username")
    return issue_api_token(db, user, name, actor=actor, scope=scope, expires_at=expires_at)


def _user_by_name(db: Session, username: str) -> User:
    user = repository.get_user_by_username(db, security.normalize_username(username.strip()))
    if user is None:
        raise NotFound(f"user {username!r} not found", field="username")
    return user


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


# --- accounts: deactivation, passwords, login sessions ---------------------------------


def get_user(db: Session, user_id: int) -> User:
    user = repository.get_user(db, user_id)
    if user is None:
        raise NotFound(f"user {user_id} not found")
    return user


def _end_credentials(db: Session, user: User, *, keep_login_session_id: int | None = None, tokens: bool) -> dict:
    now = utcnow()
    ended = repository.delete_login_sessions_of(db, user.id, keep_id=keep_login_session_id)
    revoked = repository.revoke_tokens_of(db, user.id, now) if tokens else 0
    return {"login_sessions_ended": ended, "tokens_revoked": revoked}


def update_user(
    db: Session, user_id: int, *, active: bool | None, role: str | None, actor: str, acting_user_id: int | None
) -> User:
    """An admin's change of an account: deactivate (its login sessions end and its tokens
    are revoked at once) or reactivate it, change its role. Not one's own account."""
    user = get_user(db, user_id)
    if acting_user_id == user.id and (active is False or (role is not None and role != user.role)):
        raise Conflict("you cannot deactivate your own account or change your own role")
    if role is not None and role not in ROLES:
        raise Invalid("role", f"must be one of {', '.join(ROLES)}")
    before = _user_snapshot(user)
    ended: dict = {}
    if active is not None and active != user.active:
        user.active = active
        if not active:
            ended = _end_credentials(db, user, tokens=True)
    if role is not None:
        user.role = role
    after = _user_snapshot(user)
    if after != before:
        db.flush()
        record(
            db,
            actor=actor,
            action="user.update",
            entity="user",
            entity_id=user.id,
            before=before,
            after={**after, **ended},
        )
    return user


def change_password(
    db: Session, user: User, current_password: str, new_password: str, *, keep_login_session_id: int | None
) -> None:
    """The user's own change: the current password first; their other login sessions end.

    ``user`` may be the caller's account as authenticated (detached): both argon2 steps
    run before the first statement of ``db``, so never inside a write turn.
    """
    if not security.verify_password(user.password_hash, current_password):
        raise Invalid("current_password", "is not your current password")
    validate_password(new_password)
    password_hash = security.hash_password(new_password)
    stored = get_user(db, user.id)
    stored.password_hash = password_hash
    ended = _end_credentials(db, stored, keep_login_session_id=keep_login_session_id, tokens=False)
    db.flush()
    record(db, actor=stored.username, action="user.password_change", entity="user", entity_id=stored.id, after=ended)


def reset_password(db: Session, user_id: int, new_password: str, *, actor: str) -> User:
    """An admin (or the CLI) sets a new password: every login session of the user ends."""
    validate_password(new_password)
    password_hash = security.hash_password(new_password)  # before the write turn (see create_user)
    user = get_user(db, user_id)
    user.password_hash = password_hash
    ended = _end_credentials(db, user, tokens=False)
    db.flush()
    record(db, actor=actor, action="user.password_reset", entity="user", entity_id=user.id, after=ended)
    return user


def reset_password_by_name(db: Session, username: str, new_password: str, *, actor: str) -> User:
    return reset_password(db, _user_by_name(db, username).id, new_password, actor=actor)


def deactivate_by_name(db: Session, username: str, *, actor: str) -> User:
    return update_user(db, _user_by_name(db, username).id, active=False, role=None, actor=actor, acting_user_id=None)


def list_login_sessions(db: Session, user: User) -> Sequence[LoginSession]:
    return repository.list_login_sessions(db, user.id, utcnow())


def end_own_login_session(db: Session, user: User, login_session_id: int) -> None:
    """End one of the user's login sessions (another browser, say); NotFound for someone else's."""
    login_session = repository.get_login_session_of_user(db, user.id, login_session_id)
    if login_session is None:
        raise NotFound("login session not found")
    record(
        db,
        actor=user.username,
        action="logout",
        entity="login_session",
        entity_id=login_session.id,
        before={"user_id": user.id},
        note="ended from the session list",
    )
    db.delete(login_session)
    db.flush()
