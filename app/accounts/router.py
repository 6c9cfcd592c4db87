"""JSON API of the accounts domain: login/logout/me, personal API tokens, user admin."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Request, Response, status

from app.accounts import cookies, service
from app.accounts.principal import Principal
from app.accounts.schemas import (
    LoginRequest,
    LoginResult,
    LoginSessionPublic,
    PasswordChange,
    PasswordReset,
    PrincipalPublic,
    TokenCreate,
    TokenCreated,
    TokenPublic,
    UserCreate,
    UserPublic,
    UserUpdate,
)
from app.auth.deps import (
    AdminPrincipal,
    AnyPrincipal,
    CurrentPrincipal,
    LoginDbSession,
    SignedInAdmin,
    SignedInPrincipal,
)
from app.deps import DbSession, EntityId, make_router

router = make_router(prefix="/api/v1/auth", tags=["auth"])
tokens_router = make_router(prefix="/api/v1/tokens", tags=["auth"])
users_router = make_router(prefix="/api/v1/users", tags=["users"])

# Integer primary keys are 32-bit on PostgreSQL; larger ids are simply not found.
TokenId = Annotated[int, Path(ge=1, le=2**31 - 1)]

_401 = {401: {"description": "Not authenticated (carries `WWW-Authenticate: Bearer`)"}}
_403 = {403: {"description": "CSRF token missing or invalid, or role not allowed"}}


def _principal_public(principal: Principal) -> PrincipalPublic:
    user = UserPublic.model_validate(principal.user) if principal.user is not None else None
    return PrincipalPublic(kind=principal.kind, role=principal.role, via=principal.via, user=user)


@router.post(
    "/login",
    response_model=LoginResult,
    responses={
        401: {"description": "Invalid username or password"},
        429: {"description": "Too many failed logins (see Retry-After)"},
    },
)
def login(body: LoginRequest, request: Request, response: Response, db: LoginDbSession) -> LoginResult:
    """Check the password, open a server-side session and set its cookies."""
    user, login_session, csrf_token = cookies.sign_in(db, request, response, body.username, body.password)
    return LoginResult(user=UserPublic.model_validate(user), csrf_token=csrf_token, expires_at=login_session.expires_at)


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT, responses={**_401, **_403})
def logout(request: Request, response: Response, db: DbSession, principal: AnyPrincipal) -> None:
    """End the cookie's session on the server and clear the cookies."""
    cookies.sign_out(db, request, response)


@router.get("/me", response_model=PrincipalPublic, responses=_401)
def me(principal: AnyPrincipal) -> PrincipalPublic:
    """Who the caller is and how they authenticated."""
    return _principal_public(principal)


@tokens_router.get("", response_model=list[TokenPublic], responses={**_401, **_403})
def list_tokens(db: DbSession, principal: CurrentPrincipal) -> list[TokenPublic]:
    """The caller's own API tokens (never their secrets)."""
    assert principal.user is not None
    return [TokenPublic.model_validate(t) for t in service.list_api_tokens(db, principal.user)]


@tokens_router.post("", response_model=TokenCreated, status_code=status.HTTP_201_CREATED, responses={**_401, **_403})
def create_token(body: TokenCreate, db: DbSession, principal: SignedInPrincipal) -> TokenCreated:
    """Create an API token (signed in with a password: a token cannot mint tokens); the plaintext is in this response only."""
    assert principal.user is not None
    token, plaintext = service.issue_api_token(
        db, principal.user, body.name, actor=principal.actor, scope=body.scope, expires_at=body.expires_at
    )
    return TokenCreated.model_validate({**TokenPublic.model_validate(token).model_dump(), "token": plaintext})


@tokens_router.delete(
    "/{token_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses={**_401, **_403, 404: {"description": "No such token of yours"}},
)
def revoke_token(token_id: TokenId, db: DbSession, principal: CurrentPrincipal) -> None:
    """Revoke one of the caller's tokens."""
    assert principal.user is not None
    service.revoke_api_token(db, principal.user, token_id, actor=principal.actor)


@users_router.get("", response_model=list[UserPublic], responses={**_401, **_403})
def list_users(db: DbSession, principal: AdminPrincipal) -> list[UserPublic]:
    """All accounts (admin only)."""
    return [UserPublic.model_validate(u) for u in service.list_users(db)]


@users_router.post(
    "",
    response_model=UserPublic,
    status_code=status.HTTP_201_CREATED,
    responses={**_401, **_403, 409: {"description": "Username already exists"}},
)
def create_user(body: UserCreate, db: DbSession, principal: SignedInAdmin) -> UserPublic:
    """Create an account (an admin signed in with a password)."""
    user = service.create_user(db, body.username, body.password, body.role, actor=principal.actor)
    return UserPublic.model_validate(user)


@users_router.patch("/{user_id}", response_model=UserPublic, responses={**_401, **_403})
def update_user(user_id: EntityId, body: UserUpdate, db: DbSession, principal: SignedInAdmin) -> UserPublic:
    """Deactivate (its login sessions end and its tokens are revoked at once), reactivate, or change the role."""
    assert principal.user is not None
    user = service.update_user(
        db, user_id, active=body.active, role=body.role, actor=principal.actor, acting_user_id=principal.user.id
    )
    return UserPublic.model_validate(user)


@users_router.post("/{user_id}/password", status_code=status.HTTP_204_NO_CONTENT, responses={**_401, **_403})
def reset_password(user_id: EntityId, body: PasswordReset, db: DbSession, principal: SignedInAdmin) -> None:
    """Set a new password for an account; every one of its login sessions ends."""
    service.reset_password(db, user_id, body.password, actor=principal.actor)


@router.post("/password", status_code=status.HTTP_204_NO_CONTENT, responses={**_401, **_403})
def change_password(body: PasswordChange, db: DbSession, principal: SignedInPrincipal) -> None:
    """Change your own password (the current one first); your other login sessions end."""
    assert principal.user is not None
    service.change_password(
        db, principal.user, body.current_password, body.new_password, keep_login_session_id=principal.login_session_id
    )


@router.get("/sessions", response_model=list[LoginSessionPublic], responses=_401)
def list_login_sessions(db: DbSession, principal: CurrentPrincipal) -> list[LoginSessionPublic]:
    """Your signed-in browsers (unexpired login sessions), newest first."""
    assert principal.user is not None
    return [
        LoginSessionPublic.model_validate(s).model_copy(update={"current": s.id == principal.login_session_id})
        for s in service.list_login_sessions(db, principal.user)
    ]


@router.delete("/sessions/{login_session_id}", status_code=status.HTTP_204_NO_CONTENT, responses={**_401, **_403})
def end_login_session(login_session_id: EntityId, db: DbSession, principal: CurrentPrincipal) -> None:
    """Sign one of your browsers out."""
    assert principal.user is not None
    service.end_own_login_session(db, principal.user, login_session_id)
