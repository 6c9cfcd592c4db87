"""User administration and the password policy."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import settings as hypothesis_settings
from hypothesis import strategies as st
from sqlalchemy import select

from app.accounts import security, service
from app.audit.models import AuditEvent
from app.config import Settings
from app.errors import Conflict, Invalid
from tests.accounts.conftest import PASSWORD

USERS = "/api/v1/users"


@pytest.fixture
def admin_client(client, make_user, login):
    csrf = login(make_user("root", role="admin"))
    client.headers["X-CSRF-Token"] = csrf
    return client


def test_admin_creates_and_lists_users(admin_client):
    response = admin_client.post(USERS, json={"username": "Carol", "password": PASSWORD, "role": "experimenter"})
    assert response.status_code == 201, response.text
    assert response.json()["username"] == "carol"
    assert "password" not in str(response.json())
    assert [u["username"] for u in admin_client.get(USERS).json()] == ["carol", "root"]


def test_duplicate_username_is_409(admin_client):
    admin_client.post(USERS, json={"username": "carol", "password": PASSWORD})
    response = admin_client.post(USERS, json={"username": "CAROL", "password": PASSWORD})
    assert response.status_code == 409
    assert response.json()["detail"] == "username already exists"


def test_users_endpoint_is_admin_only(client, make_user, login):
    csrf = login(make_user())
    assert client.get(USERS).status_code == 403
    response = client.post(USERS, json={"username": "eve", "password": PASSWORD}, headers={"X-CSRF-Token": csrf})
    assert response.status_code == 403


def test_users_endpoint_needs_authentication(client):
    assert client.get(USERS).status_code == 401


@pytest.mark.parametrize(
    ("length", "status", "detail"),
    [
        (7, 422, "password must be at least 8 characters"),
        (8, 201, None),
        (64, 201, None),
        (65, 422, "password must be at most 64 characters"),
    ],
)
def test_password_length_boundaries(admin_client, length, status, detail):
    response = admin_client.post(USERS, json={"username": f"user{length}", "password": "p" * length})
    assert response.status_code == status, response.text
    if detail:
        assert response.json()["detail"] == detail


def test_bad_username_is_422(admin_client):
    for name in ("ab", "white space", "x" * 65, "émile", "\u212aelvin"):
        assert admin_client.post(USERS, json={"username": name, "password": PASSWORD}).status_code == 422, name


def test_service_enforces_the_same_rules(database):
    with database.unit_of_work() as db:
        with pytest.raises(Invalid, match="password must be at most 64 characters"):
            service.create_user(db, "dave", "p" * 65, "experimenter")
        with pytest.raises(Invalid):
            service.create_user(db, "dave", PASSWORD, "superuser")
        service.create_user(db, "dave", PASSWORD, "admin")
        with pytest.raises(Conflict, match="username already exists"):
            service.create_user(db, "Dave", PASSWORD, "admin")


def test_user_creation_is_audited_without_the_password(database):
    with database.unit_of_work() as db:
        user = service.create_user(db, "dave", PASSWORD, "admin", actor="cli")
    with database.unit_of_work() as db:
        event = db.scalar(select(AuditEvent).where(AuditEvent.action == "user.create"))
        assert event.actor == "cli" and event.entity_id == str(user.id)
        assert event.after == {"username": "dave", "role": "admin", "active": True}
        assert PASSWORD not in repr((event.before, event.after, event.note))


def test_demo_user_is_created_once(client, database):
    with database.unit_of_work() as db:
        user, password = service.ensure_demo_user(db)
    assert password is not None and user.role == "experimenter"
    with database.unit_of_work() as db:
        again, none = service.ensure_demo_user(db)
    assert again.id == user.id and none is None
    assert client.post("/api/v1/auth/login", json={"username": "experimenter", "password": password}).status_code == 200


def test_rehash_when_parameters_change(database, monkeypatch):
    with database.unit_of_work() as db:
        user = service.create_user(db, "dave", PASSWORD, "admin")
        old_hash = user.password_hash
    stronger = security.PasswordHasher(time_cost=2, memory_cost=8192, parallelism=1)
    monkeypatch.setattr(security, "_hasher", stronger)
    with database.unit_of_work() as db:
        service.authenticate(db, "dave", PASSWORD, "127.0.0.1")
    with database.unit_of_work() as db:
        new_hash = db.get(type(user), user.id).password_hash
    assert new_hash != old_hash and not stronger.check_needs_rehash(new_hash)


@hypothesis_settings(max_examples=200)
@given(st.text(max_size=80))
def test_password_policy_is_length_only(password):
    rule = security.password_policy_violation(password)
    assert (rule is None) == (8 <= len(password) <= 64)


def test_production_hasher_is_argon2id_with_asvs_parameters():
    hasher = security.PRODUCTION_HASHER
    assert hasher.type.name == "ID"
    assert hasher.memory_cost >= 19 * 1024 and hasher.time_cost >= 2


@pytest.mark.parametrize("environment", ["development", "production"])
def test_only_the_test_environment_hashes_with_cheap_parameters(environment, monkeypatch, tmp_path):
    monkeypatch.setattr(security, "_hasher", None)
    security.configure_password_hashing(Settings(environment="test", data_dir=tmp_path))
    assert security.password_hasher() is security.TEST_HASHER
    cheap = security.hash_password(PASSWORD)
    security.configure_password_hashing(Settings(environment=environment, data_dir=tmp_path))
    assert "$m=65536,t=3,p=4$" in security.hash_password(PASSWORD)
    assert security.needs_rehash(cheap)  # a cheap hash is upgraded at its next sign-in


def test_losing_a_create_race_is_a_conflict_not_a_crash(database, monkeypatch):
    from app.accounts import repository

    with database.unit_of_work() as db:
        service.create_user(db, "dave", PASSWORD, "admin")
    # Simulate the other writer winning between our existence check and our insert.
    monkeypatch.setattr(repository, "get_user_by_username", lambda db, name: None)
    with database.unit_of_work() as db:
        with pytest.raises(Conflict):
            service.create_user(db, "dave", PASSWORD, "admin")
        assert len(service.list_users(db)) == 1  # the transaction is still usable
