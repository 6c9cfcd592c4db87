"""The principal abstraction leaves room for non-user callers, and the API documents itself."""

from __future__ import annotations

import pytest

from app.accounts.principal import Principal
from app.auth.deps import require_admin, require_user
from app.errors import Forbidden


def test_a_subject_principal_is_not_a_user():
    tablet = Principal(kind="subject", role="subject", via="bearer", subject_session_id=7)
    assert not tablet.is_user and tablet.actor == "subject-session:7"
    with pytest.raises(Forbidden):
        require_user(tablet)


def test_require_admin_refuses_experimenters():
    class _User:
        username = "alice"

    experimenter = Principal(kind="user", role="experimenter", via="cookie", user=_User())  # type: ignore[arg-type]
    with pytest.raises(Forbidden, match="admin role required"):
        require_admin(experimenter)


def test_openapi_documents_the_bodies(accounts_app):
    paths = accounts_app.openapi()["paths"]
    login = paths["/api/v1/auth/login"]["post"]["responses"]
    assert login["200"]["content"]["application/json"]["schema"]["$ref"].endswith("/LoginResult")
    assert {"401", "429"} <= set(login)
    created = paths["/api/v1/tokens"]["post"]["responses"]["201"]["content"]["application/json"]["schema"]
    assert created["$ref"].endswith("/TokenCreated")
    assert "409" in paths["/api/v1/users"]["post"]["responses"]
