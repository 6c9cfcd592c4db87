"""Browser sign-in shared by the JSON login and the login page: one session, the same cookies."""

from __future__ import annotations

from fastapi import Request, Response
from sqlalchemy.orm import Session

from app.accounts import security, service
from app.accounts.models import LoginSession, User


def cookie_secure(request: Request) -> bool:
    """Secure flag: forced by settings, or the request came over https (directly, or via a
    trusted proxy's X-Forwarded-Proto, which uvicorn applies to the scheme)."""
    return request.app.state.settings.secure_cookies or request.url.scheme == "https"


def client_ip(request: Request) -> str | None:
    # The connection's address, or the X-Forwarded-For of a proxy in ASSISTLAB_TRUSTED_PROXIES
    # (uvicorn applies it, `assistlab serve`); never a header any client may set.
    return request.client.host if request.client else None


def sign_in(
    db: Session, request: Request, response: Response, username: str, password: str
) -> tuple[User, LoginSession, str]:
    """Check the password, open a server-side session and set its cookies on ``response``.

    Returns the user, the login session and the session's CSRF token. Raises
    ``Unauthorized`` (wrong credentials) or ``TooManyRequests`` as ``service.authenticate``.
    """
    settings = request.app.state.settings
    # The password's argon2 check reads only: in a read transaction of its own, before the
    # request's write transaction (whose first statement takes SQLite's write turn) begins.
    with request.app.state.database.unit_of_work(write=False) as read_db:
        check = service.check_password(read_db, username, password, client_ip(request), settings=settings)
    user = service.record_sign_in(db, check, client_ip(request), settings=settings)
    service.end_login_session(db, request.cookies.get(security.SESSION_COOKIE))
    login_session, token = service.start_login_session(db, user, request.headers.get("user-agent"), settings=settings)
    csrf_token = security.csrf_token_for(request.app.state.secret_key, token)
    cookie = {
        "max_age": int(settings.session_hours * 3600),
        "path": "/",
        "samesite": "lax",
        "secure": cookie_secure(request),
    }
    response.set_cookie(security.SESSION_COOKIE, token, httponly=True, **cookie)
    # Readable by page scripts so htmx can echo it in the X-CSRF-Token header.
    response.set_cookie(security.CSRF_COOKIE, csrf_token, httponly=False, **cookie)
    return user, login_session, csrf_token


def sign_out(db: Session, request: Request, response: Response) -> None:
    """End the cookie's session on the server and clear the cookies on ``response``."""
    service.end_login_session(db, request.cookies.get(security.SESSION_COOKIE))
    secure = cookie_secure(request)
    for name, httponly in ((security.SESSION_COOKIE, True), (security.CSRF_COOKIE, False)):
        response.delete_cookie(name, path="/", samesite="lax", secure=secure, httponly=httponly)


def csrf_token_for_request(request: Request) -> str | None:
    """The CSRF token of the request's session cookie, for hidden fields in HTML forms."""
    session_token = request.cookies.get(security.SESSION_COOKIE)
    if not session_token:
        return None
    return security.csrf_token_for(request.app.state.secret_key, session_token)
