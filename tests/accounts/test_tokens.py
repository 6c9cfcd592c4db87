"""Personal API tokens: shown once, stored hashed, usable as Bearer, revocable."""

from __future__ import annotations

from sqlalchemy import select

from app.accounts import security, service
from app.accounts.models import ApiToken
from app.audit.models import AuditEvent
from tests.accounts.helpers import database_dump

TOKENS = "/api/v1/tokens"


def _create(client, csrf, name="script"):
    response = client.post(TOKENS, json={"name": name}, headers={"X-CSRF-Token": csrf})
    assert response.status_code == 201, response.text
    return response.json()


def test_token_plaintext_is_shown_once(client, make_user, login, settings):
    csrf = login(make_user())
    created = _create(client, csrf)
    assert created["token"].startswith("al_") and created["prefix"] == created["token"][:10]
    listed = client.get(TOKENS).json()
    assert [t["id"] for t in listed] == [created["id"]]
    assert "token" not in listed[0] and created["token"] not in str(listed)
    assert created["token"] not in database_dump(settings.database_url)


def test_bearer_token_authenticates_and_stamps_last_used(client, make_user, login, database):
    csrf = login(make_user())
    token = _create(client, csrf)["token"]
    client.cookies.clear()
    me = client.get("/api/v1/auth/me", headers={"Authorization": f"Bearer {token}"})
    assert me.status_code == 200
    assert me.json()["kind"] == "token" and me.json()["via"] == "bearer"
    assert me.json()["user"]["username"] == "alice"
    with database.unit_of_work() as db:
        assert db.scalar(select(ApiToken)).last_used_at is not None


def test_invalid_bearer_is_401(client):
    for value in ("Bearer al_not-a-real-token", "Bearer nonsense", "Bearer "):
        response = client.get("/api/v1/auth/me", headers={"Authorization": value})
        assert response.status_code == 401, value
        assert response.headers["www-authenticate"] == "Bearer"


def test_invalid_bearer_is_401_even_with_a_valid_cookie(client, make_user, login):
    login(make_user())
    assert client.get(TOKENS, headers={"Authorization": "Bearer al_wrong"}).status_code == 401


def test_revoked_token_stops_working(client, make_user, login):
    csrf = login(make_user())
    created = _create(client, csrf)
    assert client.delete(f"{TOKENS}/{created['id']}", headers={"X-CSRF-Token": csrf}).status_code == 204
    assert client.get(TOKENS).json()[0]["revoked_at"] is not None
    client.cookies.clear()
    assert client.get(TOKENS, headers={"Authorization": f"Bearer {created['token']}"}).status_code == 401


def test_revoking_someone_elses_or_unknown_token_is_404(client, make_user, login, database):
    make_user("bob")
    with database.unit_of_work() as db:
        bobs, _ = service.create_api_token(db, "bob", "bob's script")
    csrf = login(make_user())
    assert client.delete(f"{TOKENS}/{bobs.id}", headers={"X-CSRF-Token": csrf}).status_code == 404
    assert client.delete(f"{TOKENS}/9999", headers={"X-CSRF-Token": csrf}).status_code == 404


def test_cli_token_creation_is_audited_without_the_secret(make_user, database):
    make_user()
    with database.unit_of_work() as db:
        token, plaintext = service.create_api_token(db, "alice")
    with database.unit_of_work() as db:
        event = db.scalar(select(AuditEvent).where(AuditEvent.action == "api_token.create"))
        assert event.actor == "cli" and event.entity_id == str(token.id)
        stored = repr((event.before, event.after, event.note))
        assert plaintext not in stored and security.token_digest(plaintext) not in stored


def test_token_name_is_validated(client, make_user, login):
    csrf = login(make_user())
    response = client.post(TOKENS, json={"name": ""}, headers={"X-CSRF-Token": csrf})
    assert response.status_code == 422
