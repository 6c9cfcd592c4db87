"""Accounts: deactivation ends sessions and tokens at once; passwords changed and reset; login
sessions listed and ended; the idle timeout; tokens that cannot mint tokens, expire, or only read."""

from __future__ import annotations

import datetime as dt

from fastapi.testclient import TestClient
from sqlalchemy import update

from app.accounts.models import ApiToken, LoginSession
from app.db import utcnow

LOGIN = "/api/v1/auth/login"


def _signed_in(app, account) -> TestClient:
    c = TestClient(app)
    r = c.post(LOGIN, json={"username": account.username, "password": account.password})
    assert r.status_code == 200, r.text
    c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    return c


def _token(client, **body) -> str:
    r = client.post("/api/v1/tokens", json={"name": "script", **body})
    assert r.status_code == 201, r.text
    return r.json()["token"]


def _bearer(app, token: str) -> TestClient:
    c = TestClient(app)
    c.headers["Authorization"] = f"Bearer {token}"
    return c


def test_deactivating_a_user_ends_their_sessions_and_tokens_at_once(accounts_app, make_user):
    root = _signed_in(accounts_app, make_user("root", role="admin"))
    alice = make_user("alice")
    browser = _signed_in(accounts_app, alice)
    script = _bearer(accounts_app, _token(browser))
    assert browser.get("/api/v1/auth/me").status_code == 200 and script.get("/api/v1/auth/me").status_code == 200
    r = root.patch(f"/api/v1/users/{alice.id}", json={"active": False})
    assert r.status_code == 200 and r.json()["active"] is False
    assert browser.get("/api/v1/auth/me").status_code == 401
    assert script.get("/api/v1/auth/me").status_code == 401
    assert (
        TestClient(accounts_app).post(LOGIN, json={"username": "alice", "password": alice.password}).status_code == 401
    )
    # reactivated, the old session and token stay ended
    assert root.patch(f"/api/v1/users/{alice.id}", json={"active": True}).json()["active"] is True
    assert browser.get("/api/v1/auth/me").status_code == 401 and script.get("/api/v1/auth/me").status_code == 401
    # an admin cannot lock themselves out
    root_id = root.get("/api/v1/auth/me").json()["user"]["id"]
    assert root.patch(f"/api/v1/users/{root_id}", json={"active": False}).status_code == 409


def test_changing_a_password_needs_the_current_one_and_ends_the_other_sessions(accounts_app, make_user):
    alice = make_user("alice")
    here, elsewhere = _signed_in(accounts_app, alice), _signed_in(accounts_app, alice)
    r = here.post("/api/v1/auth/password", json={"current_password": "wrong", "new_password": "a new password"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "current_password"
    r = here.post("/api/v1/auth/password", json={"current_password": alice.password, "new_password": "short"})
    assert r.status_code == 422
    r = here.post("/api/v1/auth/password", json={"current_password": alice.password, "new_password": "a new password"})
    assert r.status_code == 204, r.text
    assert here.get("/api/v1/auth/me").status_code == 200
    assert elsewhere.get("/api/v1/auth/me").status_code == 401
    assert (
        TestClient(accounts_app).post(LOGIN, json={"username": "alice", "password": "a new password"}).status_code
        == 200
    )


def test_an_admin_resets_a_password_and_every_session_of_that_user_ends(accounts_app, make_user):
    root = _signed_in(accounts_app, make_user("root", role="admin"))
    alice = make_user("alice")
    browser = _signed_in(accounts_app, alice)
    assert root.post(f"/api/v1/users/{alice.id}/password", json={"password": "reset by admin"}).status_code == 204
    assert browser.get("/api/v1/auth/me").status_code == 401
    fresh = TestClient(accounts_app)
    assert fresh.post(LOGIN, json={"username": "alice", "password": "reset by admin"}).status_code == 200
    # an experimenter cannot, nor can an admin's token
    assert browser.post(f"/api/v1/users/{alice.id}/password", json={"password": "x" * 10}).status_code == 401
    root_token = _bearer(accounts_app, _token(root))
    assert root_token.post(f"/api/v1/users/{alice.id}/password", json={"password": "y" * 10}).status_code == 403


def test_login_sessions_are_listed_and_ended(accounts_app, make_user):
    alice = make_user("alice")
    here, other = _signed_in(accounts_app, alice), _signed_in(accounts_app, alice)
    sessions = here.get("/api/v1/auth/sessions").json()
    assert len(sessions) == 2 and sum(s["current"] for s in sessions) == 1
    theirs = next(s for s in sessions if not s["current"])
    assert here.delete(f"/api/v1/auth/sessions/{theirs['id']}").status_code == 204
    assert other.get("/api/v1/auth/me").status_code == 401 and here.get("/api/v1/auth/me").status_code == 200
    bob = _signed_in(accounts_app, make_user("bob"))
    mine = here.get("/api/v1/auth/sessions").json()[0]["id"]
    assert bob.delete(f"/api/v1/auth/sessions/{mine}").status_code == 404  # not someone else's


def test_an_idle_session_ends_before_its_absolute_expiry(accounts_app, make_user, database, settings):
    browser = _signed_in(accounts_app, make_user("alice"))
    idle = dt.timedelta(minutes=settings.session_idle_minutes)
    with database.unit_of_work() as db:
        db.execute(update(LoginSession).values(last_seen_at=utcnow() - idle + dt.timedelta(minutes=1)))
    assert browser.get("/api/v1/auth/me").status_code == 200  # still within the idle limit
    with database.unit_of_work() as db:
        db.execute(update(LoginSession).values(last_seen_at=utcnow() - idle - dt.timedelta(seconds=5)))
    assert browser.get("/api/v1/auth/me").status_code == 401


def test_a_token_cannot_mint_tokens(accounts_app, make_user):
    browser = _signed_in(accounts_app, make_user("alice"))
    script = _bearer(accounts_app, _token(browser))
    r = script.post("/api/v1/tokens", json={"name": "child"})
    assert r.status_code == 403 and "token" in r.json()["detail"]


def test_a_read_only_token_reads_and_writes_nothing(accounts_app, make_user):
    browser = _signed_in(accounts_app, make_user("alice"))
    reader = _bearer(accounts_app, _token(browser, scope="read"))
    assert reader.get("/api/v1/experiments").status_code == 200
    assert reader.get("/").status_code == 200  # pages too
    r = reader.post("/api/v1/subjects", json={"code": "S01"})
    assert r.status_code == 403 and "read-only" in r.json()["detail"]
    assert reader.post("/subjects", data={"code": "S02"}, follow_redirects=False).status_code == 403
    assert browser.get("/api/v1/tokens").json()[0]["scope"] == "read"


def test_a_token_expires(accounts_app, make_user, database):
    browser = _signed_in(accounts_app, make_user("alice"))
    soon = (utcnow() + dt.timedelta(days=1)).isoformat()
    script = _bearer(accounts_app, _token(browser, expires_at=soon))
    assert script.get("/api/v1/auth/me").status_code == 200
    with database.unit_of_work() as db:
        db.execute(update(ApiToken).values(expires_at=utcnow() - dt.timedelta(seconds=1)))
    assert script.get("/api/v1/auth/me").status_code == 401
    past = (utcnow() - dt.timedelta(days=1)).isoformat()
    assert browser.post("/api/v1/tokens", json={"name": "x", "expires_at": past}).status_code == 422
