"""CSRF: cookie-authenticated writes need the token; bearer-authenticated ones do not."""

from __future__ import annotations

from app.accounts import security

TOKENS = "/api/v1/tokens"


def test_cookie_write_without_csrf_token_is_403(client, make_user, login):
    login(make_user())
    response = client.post(TOKENS, json={"name": "laptop"})
    assert response.status_code == 403
    assert response.json()["detail"] == "CSRF token missing or invalid"


def test_cookie_write_with_wrong_csrf_token_is_403(client, make_user, login):
    login(make_user())
    other = security.csrf_token_for("x" * 48, "someone-elses-session")
    assert client.post(TOKENS, json={"name": "laptop"}, headers={"X-CSRF-Token": other}).status_code == 403


def test_cookie_write_with_csrf_header_succeeds(client, make_user, login):
    csrf = login(make_user())
    assert client.post(TOKENS, json={"name": "laptop"}, headers={"X-CSRF-Token": csrf}).status_code == 201


def test_csrf_cookie_value_works_as_header(client, make_user, login):
    login(make_user())
    csrf = client.cookies[security.CSRF_COOKIE]
    assert client.post(TOKENS, json={"name": "laptop"}, headers={"X-CSRF-Token": csrf}).status_code == 201


def test_csrf_form_field_is_accepted(client, make_user, login):
    csrf = login(make_user())
    response = client.post("/api/v1/auth/logout", data={"csrf_token": csrf})
    assert response.status_code == 204


def test_logout_without_csrf_is_403(client, make_user, login):
    login(make_user())
    assert client.post("/api/v1/auth/logout").status_code == 403
    assert client.get("/api/v1/auth/me").status_code == 200


def test_cookie_reads_need_no_csrf(client, make_user, login):
    login(make_user())
    assert client.get(TOKENS).status_code == 200


def test_bearer_write_needs_no_csrf(client, make_user, login):
    csrf = login(make_user())
    token = client.post(TOKENS, json={"name": "script"}, headers={"X-CSRF-Token": csrf}).json()["token"]
    client.cookies.clear()
    response = client.post("/api/v1/subjects", json={"code": "S01"}, headers={"Authorization": f"Bearer {token}"})
    assert response.status_code == 201
