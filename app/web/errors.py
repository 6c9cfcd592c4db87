"""Errors on page requests come back as HTML: a message in the page's flash area (htmx) or
an error page, with the same status and wording as the JSON API's."""

from __future__ import annotations

from urllib.parse import quote

from fastapi import FastAPI, Request
from fastapi.responses import RedirectResponse, Response

from app.errors import AppError, Unauthorized
from app.web.templating import is_htmx, render


class LoginRequired(Exception):
    """No valid session cookie on a page request: the browser goes to the login page."""


def _browser_navigation(request: Request) -> bool:
    """A browser loading a page (its Accept names HTML), not a script or an htmx swap."""
    return "text/html" in request.headers.get("accept", "") and not is_htmx(request)


def install_page_errors(app: FastAPI) -> None:
    json_handler = app.exception_handlers[AppError]

    @app.exception_handler(LoginRequired)
    async def _login_required(request: Request, exc: LoginRequired) -> Response:
        if is_htmx(request):
            return Response(status_code=204, headers={"HX-Redirect": "/login"})
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        return RedirectResponse(f"/login?next={quote(target, safe='')}", status_code=303)

    @app.exception_handler(AppError)
    async def _app_error(request: Request, exc: AppError) -> Response:
        if (
            isinstance(exc, Unauthorized)
            and request.method == "GET"
            and _browser_navigation(request)
            and "authorization" not in request.headers
        ):
            # a signed-out browser opening a link to a report or the QR code: the login
            # page, then back here; scripts (no text/html in Accept) keep the JSON 401
            return await _login_required(request, LoginRequired())
        if not getattr(request.state, "page", False):
            return await json_handler(request, exc)
        context = {"message": exc.message, "status_code": exc.status_code}
        if is_htmx(request):
            return render(
                request,
                "error.html",
                context,
                fragment="flash",
                status_code=exc.status_code,
                headers={"HX-Retarget": "#flash", "HX-Reswap": "innerHTML"},
            )
        return render(request, "error.html", context, status_code=exc.status_code)
