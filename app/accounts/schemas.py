"""Request and response bodies of the accounts API."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator
from pydantic_core import PydanticCustomError

from app.accounts import security
from app.validation import Name

Role = Literal["admin", "experimenter"]


class LoginRequest(BaseModel):
    # No policy check at login (it would tell an attacker the rules); only a sanity cap.
    username: str = Field(min_length=1, max_length=256)
    password: str = Field(min_length=1, max_length=1024)


class UserPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    username: str
    role: Role
    active: bool
    created_at: dt.datetime


class UserCreate(BaseModel):
    username: str = Field(json_schema_extra={"pattern": security.USERNAME_RE.pattern, "minLength": 3, "maxLength": 64})
    password: str = Field(
        json_schema_extra={"minLength": security.PASSWORD_MIN_LENGTH, "maxLength": security.PASSWORD_MAX_LENGTH}
    )
    role: Role = "experimenter"

    # Custom errors so the message is the bare rule ("must be at most 64 characters"),
    # which the app's 422 handler prefixes with the field name.
    @field_validator("username")
    @classmethod
    def _username_rule(cls, value: str) -> str:
        if not security.username_is_valid(value):
            raise PydanticCustomError("username_format", security.USERNAME_RULE)
        return security.normalize_username(value)

    @field_validator("password")
    @classmethod
    def _password_policy(cls, value: str) -> str:
        rule = security.password_policy_violation(value)
        if rule is not None:
            raise PydanticCustomError("password_policy", rule)
        return value


class LoginResult(BaseModel):
    user: UserPublic
    csrf_token: str = Field(
        description=f"Send as the {security.CSRF_HEADER} header (or form field "
        f"{security.CSRF_FORM_FIELD}) on cookie-authenticated writes."
    )
    expires_at: dt.datetime


class PrincipalPublic(BaseModel):
    kind: Literal["user", "token", "subject"]
    role: Literal["admin", "experimenter", "subject"]
    via: Literal["cookie", "bearer"]
    user: UserPublic | None = None


class TokenCreate(BaseModel):
    name: Name = Field(default="api", min_length=1, max_length=100)
    scope: Literal["read", "write"] = Field(
        default="write", description="read: GET and HEAD only; write: whatever your account may do"
    )
    expires_at: dt.datetime | None = Field(default=None, description="optional end of validity (at most ten years)")


class TokenPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    prefix: str = Field(description="The token's first characters, to tell tokens apart.")
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None
    expires_at: dt.datetime | None = None
    scope: Literal["read", "write"] = "write"


class TokenCreated(TokenPublic):
    token: str = Field(description="The secret; shown only in this response. Send as `Authorization: Bearer <token>`.")


class UserUpdate(BaseModel):
    """An admin's change of an account: ``active: false`` ends its sessions and tokens at once."""

    model_config = ConfigDict(extra="forbid")

    active: bool | None = None
    role: Role | None = None


def _policy(value: str) -> str:
    rule = security.password_policy_violation(value)
    if rule is not None:
        raise PydanticCustomError("password_policy", rule)
    return value


class PasswordChange(BaseModel):
    model_config = ConfigDict(extra="forbid")

    current_password: str = Field(min_length=1, max_length=1024)
    new_password: str = Field(
        json_schema_extra={"minLength": security.PASSWORD_MIN_LENGTH, "maxLength": security.PASSWORD_MAX_LENGTH}
    )

    @field_validator("new_password")
    @classmethod
    def _new_password_policy(cls, value: str) -> str:
        return _policy(value)


class PasswordReset(BaseModel):
    model_config = ConfigDict(extra="forbid")

    password: str = Field(
        json_schema_extra={"minLength": security.PASSWORD_MIN_LENGTH, "maxLength": security.PASSWORD_MAX_LENGTH}
    )

    @field_validator("password")
    @classmethod
    def _password_policy(cls, value: str) -> str:
        return _policy(value)


class LoginSessionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    created_at: dt.datetime
    last_seen_at: dt.datetime
    expires_at: dt.datetime
    user_agent: str | None
    current: bool = Field(default=False, description="the session of this request")
