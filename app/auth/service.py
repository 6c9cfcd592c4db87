"""Who is calling: the principal of a request's bearer token, login-session cookie or tablet device cookie."""

from __future__ import annotations

import datetime as dt

from sqlalchemy.orm import Session

from app.accounts import repository, security
from app.accounts.principal import Principal
from app.accounts.service import INVALID_TOKEN, TOUCH_INTERVAL
from app.config import Settings
from app.db import utcnow
from app.errors import Unauthorized
from app.tablet import repository as tablet_repo
from app.tablet.security import DEVICE_TOUCH_INTERVAL

__all__ = [
    "INVALID_TOKEN",
    "configure_session_limits",
    "resolve_principal",
    "resolve_subject_principal",
    "touch_principal",
]

_idle_timeout = dt.timedelta(minutes=Settings.model_fields["session_idle_minutes"].default)


def configure_session_limits(settings: Settings) -> None:
    """This process's idle timeout of login sessions (ASSISTLAB_SESSION_IDLE_MINUTES), set at start-up."""
    global _idle_timeout
    _idle_timeout = dt.timedelta(minutes=settings.session_idle_minutes)


def resolve_principal(
    db: Session,
    cookie_token: str | None,
    bearer: str | None,
    *,
    touch: bool = True,
    device_token: str | None = None,
) -> Principal | None:
    """Who the request is from: a bearer token, else the session cookie, else a tablet's device cookie.

    An invalid bearer token raises Unauthorized (a script should hear about it); a
    missing, unknown or expired cookie yields None (anonymous). A valid device cookie
    (``device_token``) gives a ``subject`` principal confined to its session, which
    ``require_user`` refuses (403). With ``touch`` the last-seen/last-used stamp is
    written in ``db`` when due; otherwise the caller may pass the principal to
    ``touch_principal`` in a write transaction.
    """
    now = utcnow()
    if bearer:
        if not bearer.startswith(security.API_TOKEN_PREFIX):
            raise Unauthorized(INVALID_TOKEN)
        found = repository.get_api_token(db, security.token_digest(bearer))
        if found is None or found[0].revoked_at is not None or not found[1].active:
            raise Unauthorized(INVALID_TOKEN)
        token, user = found
        if token.expires_at is not None and token.expires_at <= now:
            raise Unauthorized(INVALID_TOKEN)
        principal = Principal(
            kind="token",
            role=user.role,
            via="bearer",
            user=user,
            username=user.username,
            api_token_id=token.id,  # type: ignore[arg-type]
            read_only=token.scope == "read",
            touch_due=token.last_used_at is None or now - token.last_used_at >= TOUCH_INTERVAL,
        )
    elif cookie_token and (user_principal := _login_session_principal(db, cookie_token, now)) is not None:
        principal = user_principal
    elif device_token:
        subject = resolve_subject_principal(db, device_token, now=now)
        if subject is None:
            return None
        principal = subject
    else:
        return None
    if touch and principal.touch_due:
        touch_principal(db, principal)
    return principal


def _login_session_principal(db: Session, cookie_token: str, now: dt.datetime) -> Principal | None:
    found_session = repository.get_login_session(db, security.token_digest(cookie_token))
    if found_session is None:
        return None
    login_session, user = found_session
    if login_session.expires_at <= now or not user.active:
        return None
    # Idle: unused for longer than the idle timeout (last_seen_at is stamped at most every
    # TOUCH_INTERVAL, so a session ends within a minute of its idle limit).
    if now - login_session.last_seen_at > _idle_timeout:
        return None
    return Principal(
        kind="user",
        role=user.role,
        via="cookie",
        user=user,
        username=user.username,
        login_session_id=login_session.id,  # type: ignore[arg-type]
        touch_due=now - login_session.last_seen_at >= TOUCH_INTERVAL,
    )


def resolve_subject_principal(db: Session, device_token: str, *, now: dt.datetime | None = None) -> Principal | None:
    """The ``subject`` principal of a paired tablet's device cookie; None if unknown, revoked or expired."""

    now = now or utcnow()
    device = tablet_repo.get_device_by_hash(db, security.token_digest(device_token))
    if device is None or device.revoked_at is not None or device.expires_at <= now:
        return None
    return Principal(
        kind="subject",
        role="subject",
        via="cookie",
        subject_session_id=device.session_id,
        tablet_device_id=device.id,
        touch_due=now - device.last_seen_at >= DEVICE_TOUCH_INTERVAL,
    )


def touch_principal(db: Session, principal: Principal) -> None:
    """Stamp last_used_at / last_seen_at (bookkeeping, not audited)."""
    now = utcnow()
    if principal.tablet_device_id is not None:
        tablet_repo.touch_device(db, principal.tablet_device_id, now)
    elif principal.api_token_id is not None:
        repository.touch_api_token(db, principal.api_token_id, now)
    elif principal.login_session_id is not None:
        repository.touch_login_session(db, principal.login_session_id, now)
