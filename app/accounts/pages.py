"""Pages of the accounts domain: the login form and logout."""

from __future__ import annotations

from typing import Annotated

from fastapi import Form, Request
from fastapi.responses import RedirectResponse, Response

from app.accounts import cookies
from app.auth.deps import LoginDbSession, OptionalPrincipal, PageUser
from app.deps import DbSession, make_router
from app.errors import TooManyRequests, Unauthorized
from app.web.templating import render

router = make_router(include_in_schema=False)


def _safe_next(target: str | None) -> str:
    # Only a path on this site: never "//evil.example" or an absolute URL.
    if target and target.startswith("/") and not target.startswith("//") and "\\" not in target:
        return target
    return "/"


@router.get("/login")
def login_page(request: Request, principal: OptionalPrincipal, next: str = "/") -> Response:
    if principal is not None and principal.is_user:
        return RedirectResponse(_safe_next(next), status_code=303)
    return render(request, "auth/login.html", {"next": _safe_next(next), "username": "", "error": None})


@router.post("/login")
def login(
    request: Request,
    db: LoginDbSession,
    username: Annotated[str, Form()] = "",
    password: Annotated[str, Form()] = "",
    next: Annotated[str, Form()] = "/",
) -> Response:
    """The same rules as ``POST /api/v1/auth/login``; on success 303 to the page asked for."""
    response = RedirectResponse(_safe_next(next), status_code=303)
    try:
        cookies.sign_in(db, request, response, username, password)
    except (Unauthorized, TooManyRequests) as exc:
        # Returned, not raised: the failed attempt (rate limiting) must still commit.
        return render(
            request,
            "auth/login.html",
            {"next": _safe_next(next), "username": username, "error": exc.message},
            status_code=exc.status_code,
        )
    return response


@router.post("/logout")
def logout(request: Request, db: DbSession, principal: PageUser) -> Response:
    response = RedirectResponse("/login", status_code=303)
    cookies.sign_out(db, request, response)
    return response
