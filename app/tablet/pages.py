"""Pages of the tablet: pairing by code or a confirmed link, the subject's tablet page, the experimenter's pairing panel."""

from __future__ import annotations

from typing import Annotated

from fastapi import Form, Request, Response, status
from fastapi.responses import RedirectResponse

from app.accounts.cookies import client_ip, cookie_secure
from app.auth.access import PageSessionExperimenter
from app.auth.deps import PageUser
from app.auth.service import resolve_subject_principal
from app.deps import DbSession, EntityId, make_router
from app.errors import TooManyRequests, Unauthorized
from app.tablet import security, service
from app.tablet.router import pairing_offer
from app.web.templating import render

router = make_router(include_in_schema=False)


def _set_device_cookie(request: Request, response: Response, device_token: str) -> None:
    settings = request.app.state.settings
    response.set_cookie(
        security.DEVICE_COOKIE,
        device_token,
        max_age=int(settings.session_hours * 3600),
        path="/",
        httponly=True,
        samesite="lax",
        secure=cookie_secure(request),
    )


def _paired(request: Request, device_token: str) -> RedirectResponse:
    response = RedirectResponse("/tablet", status_code=status.HTTP_303_SEE_OTHER)
    _set_device_cookie(request, response, device_token)
    return response


def _pair_form(request: Request, *, error: str | None = None, code: str = "", status_code: int = 200) -> Response:
    return render(request, "tablet/pair.html", {"error": error, "code": code}, status_code=status_code)


@router.get("/pair")
def pair_form(request: Request) -> Response:
    """Where a tablet types the 6-character code shown on the experimenter's screen.

    A pairing link (``/pair#<token>``) opens this page too; its script (static/js/pair.js)
    moves the token from the fragment into the confirm form. Nothing is spent by a GET.
    """
    return _pair_form(request)


@router.post("/pair")
def pair(
    request: Request,
    db: DbSession,
    code: Annotated[str, Form(max_length=40)] = "",
    token: Annotated[str, Form(max_length=100)] = "",
) -> Response:
    """Pair this browser: with a typed ``code``, or the ``token`` of a confirmed pairing link."""
    settings = request.app.state.settings
    user_agent = request.headers.get("user-agent")
    try:
        if token:
            _device, device_token = service.exchange_token(db, token, user_agent, client_ip(request), settings=settings)
        else:
            _device, device_token = service.exchange_code(db, code, user_agent, client_ip(request), settings=settings)
    except Unauthorized:
        # The failure row must be committed: answer normally (the form again), not by raising.
        error = (
            "This pairing link has expired or was already used. Ask for a new one."
            if token
            else "That code did not work. Check it, or ask for a new one."
        )
        return _pair_form(request, error=error, code=code, status_code=status.HTTP_401_UNAUTHORIZED)
    except TooManyRequests:
        return _pair_form(
            request,
            error="Too many wrong codes. Wait a few minutes, then try again.",
            status_code=status.HTTP_429_TOO_MANY_REQUESTS,
        )
    return _paired(request, device_token)


@router.get("/tablet")
def tablet_page(request: Request, db: DbSession) -> Response:
    """The subject's screen: its templates and state, which static/js/tablet.js renders."""
    device_token = request.cookies.get(security.DEVICE_COOKIE)
    subject = resolve_subject_principal(db, device_token) if device_token else None
    if subject is None or device_token is None:
        return RedirectResponse("/pair", status_code=status.HTTP_303_SEE_OTHER)
    assert subject.subject_session_id is not None
    state = service.tablet_state(db, subject.subject_session_id, data_dir=request.app.state.settings.data_dir)
    csrf = security.device_csrf_token(request.app.state.secret_key, device_token)
    return render(request, "tablet/tablet.html", {"state": state, "tablet_csrf": csrf})


@router.post("/sessions/{session_id}/pairing")
def pairing_panel(
    session_id: EntityId, grant: PageSessionExperimenter, request: Request, db: DbSession, principal: PageUser
) -> Response:
    """A new pairing offer as an HTML panel (the session runner swaps it in with htmx)."""
    pairing, token, code = service.create_pairing(db, session_id, actor=principal.actor)
    offer = pairing_offer(request, session_id, token, code, pairing.expires_at)
    return render(
        request,
        "tablet/pairing.html",
        {"offer": offer, "session_id": session_id, "pairing_id": pairing.id},
        fragment="pairing",
    )


@router.get("/sessions/{session_id}/pairing/{pairing_id}")
def pairing_settled(
    session_id: EntityId,
    pairing_id: EntityId,
    grant: PageSessionExperimenter,
    request: Request,
    db: DbSession,
    shown: bool = False,
) -> Response:
    """The panel's poll: 204 while the offer is open; then "paired" or "expired" with a button
    for a new one; with ``shown`` (the panel's word that "Tablet paired." has been read), the button alone."""
    settled = service.pairing_settlement(db, session_id, pairing_id)
    if settled == "open":
        return Response(status_code=status.HTTP_204_NO_CONTENT, headers={"Cache-Control": "no-store"})
    return render(
        request,
        "tablet/pairing.html",
        {"settled": settled, "session_id": session_id, "pairing_id": pairing_id},
        fragment="again" if shown else "settled",
        force_fragment=True,
    )
