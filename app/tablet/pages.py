"""Pages of the tablet: pairing by code or link, the subject's tablet page, the experimenter's pairing panel and QR."""

from __future__ import annotations

import io
from typing import Annotated

import segno
from fastapi import Form, Query, Request, Response, status
from fastapi.responses import RedirectResponse

from app.accounts.cookies import client_ip, cookie_secure
from app.auth.deps import CurrentPrincipal, PageUser
from app.auth.service import resolve_subject_principal
from app.db import Database
from app.deps import DbSession, EntityId, make_router
from app.errors import NotFound, TooManyRequests, Unauthorized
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
    """Where a tablet types the 6-character code shown on the experimenter's screen."""
    return _pair_form(request)


@router.post("/pair")
def pair_with_code(request: Request, db: DbSession, code: Annotated[str, Form(max_length=40)] = "") -> Response:
    try:
        _device, device_token = service.exchange_code(
            db, code, request.headers.get("user-agent"), client_ip(request), settings=request.app.state.settings
        )
    except Unauthorized:
        # The failure row must be committed: answer normally (the form again), not by raising.
        return _pair_form(
            request,
            error="That code did not work. Check it, or ask for a new one.",
            code=code,
            status_code=status.HTTP_401_UNAUTHORIZED,
        )
    except TooManyRequests:
        return _pair_form(
            request,
            error="Too many wrong codes. Wait a few minutes, then try again.",
            status_code=status.HTTP_429_TOO_MANY_REQUESTS,
        )
    return _paired(request, device_token)


@router.get("/pair/{token}")
def pair_with_link(token: str, request: Request) -> Response:
    """Opening the pairing link (or its QR code) pairs this browser.

    A GET that writes (a link must work when opened), so it takes a write transaction of
    its own rather than the read session GETs get; it commits before the cookie is sent.
    """
    if len(token) > 100:
        return _pair_form(request, error="This pairing link is not valid.", status_code=status.HTTP_401_UNAUTHORIZED)
    database: Database = request.app.state.database
    try:
        with database.unit_of_work(write=True) as db:
            _device, device_token = service.exchange_token(
                db, token, request.headers.get("user-agent"), settings=request.app.state.settings
            )
    except Unauthorized:
        return _pair_form(
            request,
            error="This pairing link has expired or was already used. Ask for a new one.",
            status_code=status.HTTP_401_UNAUTHORIZED,
        )
    return _paired(request, device_token)


@router.get("/tablet")
def tablet_page(request: Request, db: DbSession) -> Response:
    """The subject's screen; its fragment (``screen`` block) for htmx requests."""
    device_token = request.cookies.get(security.DEVICE_COOKIE)
    subject = resolve_subject_principal(db, device_token) if device_token else None
    if subject is None or device_token is None:
        return RedirectResponse("/pair", status_code=status.HTTP_303_SEE_OTHER)
    assert subject.subject_session_id is not None
    state = service.tablet_state(db, subject.subject_session_id)
    csrf = security.device_csrf_token(request.app.state.secret_key, device_token)
    return render(request, "tablet/tablet.html", {"state": state, "tablet_csrf": csrf}, fragment="screen")


@router.post("/sessions/{session_id}/pairing")
def pairing_panel(session_id: EntityId, request: Request, db: DbSession, principal: PageUser) -> Response:
    """A new pairing offer as an HTML panel (the session runner swaps it in with htmx)."""
    pairing, token, code = service.create_pairing(db, session_id, actor=principal.actor)
    offer = pairing_offer(request, session_id, token, code, pairing.expires_at)
    return render(
        request,
        "tablet/pairing.html",
        {"offer": offer, "session_id": session_id, "pairing_id": pairing.id},
        fragment="pairing",
    )


@router.get("/sessions/{session_id}/pairing/qr.svg")
def pairing_qr(
    session_id: EntityId,
    request: Request,
    db: DbSession,
    principal: CurrentPrincipal,
    token: Annotated[str, Query(max_length=100)],
) -> Response:
    """The pairing url as a QR code; only for a live pairing token of this session."""
    if not service.qr_token_is_live(db, session_id, token):
        raise NotFound("no live pairing offer for this session")
    base = str(request.base_url).rstrip("/")
    buffer = io.BytesIO()
    segno.make(f"{base}/pair/{token}", error="m").save(
        buffer, kind="svg", scale=8, border=3, xmldecl=False, dark="#1d2733", light="#ffffff", title="Pairing QR code"
    )
    return Response(
        buffer.getvalue(),
        media_type="image/svg+xml",
        headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"},
    )


@router.get("/sessions/{session_id}/pairing/{pairing_id}")
def pairing_settled(
    session_id: EntityId, pairing_id: EntityId, request: Request, db: DbSession, principal: PageUser
) -> Response:
    """The panel's poll: 204 while the offer is open; then "paired" or "expired" with a button for a new one."""
    settled = service.pairing_settlement(db, session_id, pairing_id)
    if settled == "open":
        return Response(status_code=status.HTTP_204_NO_CONTENT, headers={"Cache-Control": "no-store"})
    return render(
        request,
        "tablet/pairing.html",
        {"settled": settled, "session_id": session_id},
        fragment="settled",
        force_fragment=True,
    )
