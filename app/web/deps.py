"""Page dependencies: the signed-in experimenter, or a redirect to the login page."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from app.accounts.deps import OptionalPrincipal, require_principal
from app.accounts.principal import Principal
from app.errors import Forbidden


class LoginRequired(Exception):
    """No valid session cookie on a page request: the browser goes to the login page."""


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


PageUser = Annotated[Principal, Depends(require_page_user)]
