"""Authentication dependencies: who is calling, CSRF on cookie writes, role checks."""

from __future__ import annotations

import hmac
import logging
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from app.accounts import security
from app.accounts.cookies import csrf_token_for_request
from app.accounts.principal import Principal
from app.auth import service
from app.db import Database
from app.deps import SAFE_METHODS
from app.errors import Forbidden, ServiceBusy, Unauthorized
from app.tablet.security import DEVICE_COOKIE, device_csrf_token
from app.web.errors import LoginRequired

__all__ = [
    "AdminPrincipal",
    "AnyPrincipal",
    "CurrentPrincipal",
    "LoginDbSession",
    "OptionalPrincipal",
    "PageUser",
    "Principal",
    "SignedInAdmin",
    "SignedInPrincipal",
    "SubjectPrincipal",
    "csrf_token_for_request",
    "get_login_db",
    "get_principal",
    "require_admin",
    "require_principal",
    "require_subject",
    "require_user",
]

log = logging.getLogger("assistlab.auth")

CSRF_FAILED = "CSRF token missing or invalid"
FORM_TYPES = ("application/x-www-form-urlencoded", "multipart/form-data")


def _bearer(request: Request) -> str | None:
    # Other schemes (e.g. Basic from a reverse proxy's own auth) are not ours: ignore them.
    scheme, _, value = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer":
        return None
    value = value.strip()
    if not value:
        raise Unauthorized(service.INVALID_TOKEN)
    return value


def get_principal(request: Request) -> Principal | None:
    """The caller from ``Authorization: Bearer`` or the session cookie; None if anonymous.

    An invalid bearer token is a 401; an unknown or expired cookie is anonymous.
    """
    cookie, bearer, device = (
        request.cookies.get(security.SESSION_COOKIE),
        _bearer(request),
        request.cookies.get(DEVICE_COOKIE),
    )
    with _auth_read(request) as read_db:
        principal = service.resolve_principal(read_db, cookie, bearer, touch=False, device_token=device)
    _touch(request, principal)
    return principal


def _auth_read(request: Request):
    # The caller is looked up in a short read transaction of its own, whose connection is
    # back in the pool before this dependency returns: no request holds a pooled
    # connection across FastAPI's hand-off to another thread-pool slot (the access
    # dependency's, the handler's). Were the lookup the request's own session, a burst of
    # requests would each hold one connection while waiting for a thread and a second
    # connection, and the pool would deadlock (every checkout waiting for its timeout).
    # On SQLite a write request's own transaction would also take the writers' turn at
    # the lookup and hold it into the handler. A token revoked between the lookup and the
    # handler is the same race as a token revoked just after the request.
    database: Database = request.app.state.database
    return database.unit_of_work(write=False)


def _touch(request: Request, principal: Principal | None) -> None:
    # The last-seen stamp is bookkeeping: it is written in a short write transaction of
    # its own, after the lookup's connection went back to the pool (one connection at a
    # time per request), and a stamp that finds the database busy is skipped (the next
    # request writes it) rather than failing the request.
    if principal is None or not principal.touch_due:
        return
    database: Database = request.app.state.database
    try:
        with database.unit_of_work() as write_db:
            service.touch_principal(write_db, principal)
    except ServiceBusy:
        log.info("last-seen stamp skipped: the database is busy")
    except OperationalError as exc:
        if "database is locked" not in str(exc.orig):  # SQLite locked by a writer outside the gate
            raise
        log.info("last-seen stamp skipped: the database is locked")


async def _submitted_csrf_token(request: Request) -> str | None:
    header = request.headers.get(security.CSRF_HEADER)
    if header:
        return header
    if request.headers.get("content-type", "").startswith(FORM_TYPES):
        form = await request.form()
        value = form.get(security.CSRF_FORM_FIELD)
        return value if isinstance(value, str) else None
    return None


async def require_principal(
    request: Request, principal: Annotated[Principal | None, Depends(get_principal)]
) -> Principal:
    """Any authenticated caller; cookie-authenticated writes must carry the CSRF token."""
    if principal is None:
        raise Unauthorized("authentication required")
    if principal.via == "cookie" and request.method not in SAFE_METHODS:
        session_token = request.cookies.get(security.SESSION_COOKIE, "")
        submitted = await _submitted_csrf_token(request)
        if not security.csrf_token_matches(request.app.state.secret_key, session_token, submitted):
            raise Forbidden(CSRF_FAILED)
    return principal


def require_user(principal: Annotated[Principal, Depends(require_principal)]) -> Principal:
    """An experimenter or admin (by cookie or API token); 403 for e.g. a subject tablet."""
    if not principal.is_user:
        raise Forbidden("an experimenter or admin account is required")
    return principal


def require_admin(principal: Annotated[Principal, Depends(require_user)]) -> Principal:
    if principal.role != "admin":
        raise Forbidden("admin role required")
    return principal


async def _submitted_csrf_for_write(request: Request) -> str | None:
    # Reading a form body needs the event loop; the database work of require_subject must
    # not run there (it would block every other request while SQLite waits for a lock).
    if request.method in SAFE_METHODS:
        return None
    return await _submitted_csrf_token(request)


def require_subject(
    request: Request, submitted: Annotated[str | None, Depends(_submitted_csrf_for_write)]
) -> Principal:
    """A paired subject tablet (its device cookie only); its writes must carry its CSRF token.

    An experimenter's own cookie or token is not a tablet: the tablet routes answer 401
    to anything but a device cookie, and the experimenter routes 403 to a device cookie.
    A plain ``def``: FastAPI runs it in the thread pool, off the event loop.
    """

    device_token = request.cookies.get(DEVICE_COOKIE)
    principal = None
    if device_token:
        with _auth_read(request) as read_db:  # see _auth_read
            principal = service.resolve_subject_principal(read_db, device_token)
    if principal is None:
        raise Unauthorized("this tablet is not paired with a session")
    if request.method not in SAFE_METHODS:
        expected = device_csrf_token(request.app.state.secret_key, device_token or "")
        if not submitted or not hmac.compare_digest(expected, submitted):
            raise Forbidden(CSRF_FAILED)
    _touch(request, principal)
    return principal


def get_login_db(request: Request) -> Iterator[Session]:
    """The login request's session: like ``app.deps.get_db``, but a refused login is committed.

    The failure row (rate limiting) and its audit event must outlive the 401 that
    reports them; any other error rolls back as usual.
    """
    database: Database = request.app.state.database
    session = database.session(write=True)
    try:
        yield session
        session.commit()
    except Unauthorized:
        session.commit()
        raise
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


async def require_scoped_user(request: Request, principal: Annotated[Principal, Depends(require_user)]) -> Principal:
    """`require_user`; and a read-only API token may only read (403 on any other method).

    These checks are ``async``: no I/O, so no hand-off to the thread pool for them.
    """
    if principal.read_only and request.method not in SAFE_METHODS:
        raise Forbidden("this API token is read-only")
    return principal


async def require_scoped_admin(principal: Annotated[Principal, Depends(require_scoped_user)]) -> Principal:
    """`require_admin`, with the read-only scope of `require_scoped_user`."""
    if principal.role != "admin":
        raise Forbidden("admin role required")
    return principal


async def require_signed_in(principal: Annotated[Principal, Depends(require_scoped_user)]) -> Principal:
    """A person signed in with a password (a login cookie), not an API token.

    For what makes or changes credentials (tokens, accounts, passwords): a stolen token
    cannot mint tokens that outlive it, nor accounts.
    """
    if principal.via != "cookie":
        raise Forbidden("sign in with your password to do this: an API token cannot")
    return principal


OptionalPrincipal = Annotated[Principal | None, Depends(get_principal)]
AnyPrincipal = Annotated[Principal, Depends(require_principal)]
CurrentPrincipal = Annotated[Principal, Depends(require_scoped_user)]
AdminPrincipal = Annotated[Principal, Depends(require_scoped_admin)]
SignedInPrincipal = Annotated[Principal, Depends(require_signed_in)]


async def require_signed_in_admin(principal: SignedInPrincipal) -> Principal:
    """An admin signed in with a password (account changes are not for tokens)."""
    if principal.role != "admin":
        raise Forbidden("admin role required")
    return principal


SignedInAdmin = Annotated[Principal, Depends(require_signed_in_admin)]
SubjectPrincipal = Annotated[Principal, Depends(require_subject)]
LoginDbSession = Annotated[Session, Depends(get_login_db, scope="function")]


async def require_page_user(request: Request, principal: OptionalPrincipal) -> Principal:
    """An experimenter or admin by cookie; CSRF checked on writes as for the JSON API.

    Marks the request as a page request, so errors come back as HTML (`app.web.errors`).
    """
    request.state.page = True
    if principal is None:
        raise LoginRequired()
    await require_principal(request, principal)
    if not principal.is_user:
        raise Forbidden("an experimenter or admin account is required")
    request.state.principal = principal
    return principal


async def require_scoped_page_user(
    request: Request, principal: Annotated[Principal, Depends(require_page_user)]
) -> Principal:
    """`require_page_user`; a read-only API token only reads pages."""
    if principal.read_only and request.method not in SAFE_METHODS:
        raise Forbidden("this API token is read-only")
    return principal


PageUser = Annotated[Principal, Depends(require_scoped_page_user)]
