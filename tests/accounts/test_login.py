"""Login, sessions and logout, as a browser sees them."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import func, select, update

from app.accounts import security
from app.accounts.models import LoginFailure, LoginSession
from app.audit.models import AuditEvent
from app.audit.service import verify
from app.db import utcnow
from tests.accounts.helpers import database_dump

LOGIN = "/api/v1/auth/login"
ME = "/api/v1/auth/me"


def test_login_sets_httponly_lax_session_cookie_and_readable_csrf_cookie(client, make_user):
    alice = make_user()
    response = client.post(LOGIN, json={"username": "alice", "password": alice.password})
    assert response.status_code == 200
    body = response.json()
    assert body["user"]["username"] == "alice" and body["user"]["role"] == "experimenter"
    assert "password_hash" not in body["user"]
    cookies = {h.split("=", 1)[0]: h for h in response.headers.get_list("set-cookie")}
    session_cookie = cookies[security.SESSION_COOKIE].lower()
    assert "httponly" in session_cookie and "samesite=lax" in session_cookie and "path=/" in session_cookie
    assert "secure" not in session_cookie  # plain http test server
    csrf_cookie = cookies[security.CSRF_COOKIE].lower()
    assert "httponly" not in csrf_cookie and body["csrf_token"].lower() in csrf_cookie
    me = client.get(ME)
    assert me.status_code == 200
    assert me.json()["kind"] == "user" and me.json()["via"] == "cookie"


def test_cookie_is_secure_over_https_and_a_clients_own_forwarded_proto_is_not_believed(accounts_app, make_user):
    """Behind a trusted proxy uvicorn turns its X-Forwarded-Proto into the scheme (served tests:
    tests/security/test_served.py); a header any client sends is not evidence of https."""
    from fastapi.testclient import TestClient

    alice = make_user()
    body = {"username": "alice", "password": alice.password}
    with TestClient(accounts_app, base_url="https://testserver") as https:
        cookie = next(
            h
            for h in https.post(LOGIN, json=body).headers.get_list("set-cookie")
            if h.startswith(security.SESSION_COOKIE)
        )
        assert "secure" in cookie.lower()
    with TestClient(accounts_app) as plain:
        response = plain.post(LOGIN, json=body, headers={"X-Forwarded-Proto": "https"})
        cookie = next(h for h in response.headers.get_list("set-cookie") if h.startswith(security.SESSION_COOKIE))
        assert "secure" not in cookie.lower()


def test_username_is_case_insensitive(client, make_user):
    alice = make_user()
    assert client.post(LOGIN, json={"username": " Alice ", "password": alice.password}).status_code == 200


def test_database_holds_only_hashes(client, make_user, settings):
    alice = make_user()
    client.post(LOGIN, json={"username": "alice", "password": alice.password})
    session_token = client.cookies[security.SESSION_COOKIE]
    dump = database_dump(settings.database_url)
    assert session_token not in dump and alice.password not in dump
    assert security.token_digest(session_token) in dump


def test_wrong_password_is_401_with_www_authenticate(client, make_user):
    make_user()
    response = client.post(LOGIN, json={"username": "alice", "password": "wrong password"})
    assert response.status_code == 401
    assert response.json()["detail"] == "invalid username or password"
    assert response.headers["www-authenticate"] == "Bearer"
    assert security.SESSION_COOKIE not in client.cookies


def test_unknown_user_is_401_and_pays_for_a_hash(client, make_user, monkeypatch):
    make_user()
    verified: list[str] = []

    class SpyHasher(security.PasswordHasher):
        def verify(self, password_hash, password):
            verified.append(password_hash)
            return super().verify(password_hash, password)

    current = security.password_hasher()
    spy = SpyHasher(time_cost=current.time_cost, memory_cost=current.memory_cost, parallelism=current.parallelism)
    monkeypatch.setattr(security, "_hasher", spy)
    response = client.post(LOGIN, json={"username": "nobody", "password": "whatever123"})
    assert response.status_code == 401
    assert response.json()["detail"] == "invalid username or password"
    assert verified == [security.dummy_hash()]


def test_failed_logins_are_rate_limited_per_username(client, make_user, settings):
    alice = make_user()
    for _ in range(settings.login_max_failures):
        assert client.post(LOGIN, json={"username": "alice", "password": "wrong password"}).status_code == 401
    response = client.post(LOGIN, json={"username": "alice", "password": alice.password})
    assert response.status_code == 429
    assert 1 <= int(response.headers["retry-after"]) <= settings.login_window_seconds


def test_failed_logins_are_rate_limited_per_ip(client, make_user, settings):
    make_user()
    for i in range(settings.login_address_max_failures):
        client.post(LOGIN, json={"username": f"guess{i}", "password": "wrong password"})
    assert client.post(LOGIN, json={"username": "alice", "password": "anything"}).status_code == 429


def test_failures_age_out_of_the_window(client, make_user, settings, database):
    alice = make_user()
    for _ in range(settings.login_max_failures):
        client.post(LOGIN, json={"username": "alice", "password": "wrong password"})
    long_ago = utcnow() - dt.timedelta(seconds=settings.login_window_seconds + 1)
    with database.unit_of_work() as db:
        db.execute(update(LoginFailure).values(at=long_ago))
    assert client.post(LOGIN, json={"username": "alice", "password": alice.password}).status_code == 200


def test_login_failure_is_audited_without_the_password(client, make_user, database):
    make_user()
    client.post(LOGIN, json={"username": "alice", "password": "my-secret-guess"})
    with database.unit_of_work() as db:
        events = db.scalars(select(AuditEvent).where(AuditEvent.action == "login.fail")).all()
        assert len(events) == 1
        assert "my-secret-guess" not in repr([(e.before, e.after, e.note) for e in events])
        assert verify(db).ok


def test_expired_session_is_anonymous(client, make_user, login, database):
    login(make_user())
    with database.unit_of_work() as db:
        db.execute(update(LoginSession).values(expires_at=utcnow() - dt.timedelta(seconds=1)))
    response = client.get(ME)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"


def test_logout_ends_the_session_on_the_server(client, make_user, login, database):
    csrf = login(make_user())
    session_token = client.cookies[security.SESSION_COOKIE]
    response = client.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf})
    assert response.status_code == 204
    with database.unit_of_work() as db:
        assert db.scalar(select(func.count()).select_from(LoginSession)) == 0
    # Replaying the old cookie does not work any more.
    client.cookies.set(security.SESSION_COOKIE, session_token)
    assert client.get(ME).status_code == 401


def test_relogin_replaces_the_previous_session(client, make_user, login, database):
    alice = make_user()
    login(alice)
    login(alice)
    with database.unit_of_work() as db:
        assert db.scalar(select(func.count()).select_from(LoginSession)) == 1


def test_last_seen_is_stamped_on_reads(client, make_user, login, database):
    login(make_user())
    a_while_ago = utcnow() - dt.timedelta(minutes=30)  # within the idle timeout
    with database.unit_of_work() as db:
        db.execute(update(LoginSession).values(last_seen_at=a_while_ago))
    assert client.get(ME).status_code == 200
    with database.unit_of_work() as db:
        assert db.scalar(select(LoginSession)).last_seen_at > a_while_ago + dt.timedelta(minutes=29)
