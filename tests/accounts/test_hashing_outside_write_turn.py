"""argon2 work (tens of milliseconds of CPU each) never runs inside a write transaction: 16
sign-ins at once used to hold the write turn for each hash and every other write waited."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event

from app.accounts import security

LOGIN = "/api/v1/auth/login"


@pytest.fixture
def hashed_in_write(database, monkeypatch):
    """For each argon2 call: how many write transactions were open in this process at that moment."""
    open_writes: set[int] = set()
    began_writes: list[int] = []

    def began(conn):
        if conn.get_execution_options().get("assistlab_write"):
            open_writes.add(id(conn.connection))
            began_writes.append(1)

    def ended(conn):
        open_writes.discard(id(conn.connection))

    event.listen(database.engine, "begin", began)
    event.listen(database.engine, "commit", ended)
    event.listen(database.engine, "rollback", ended)
    seen: list[tuple[str, int]] = []
    seen_writes = began_writes  # the watch works: sign-ins do write
    for name in ("hash_password", "verify_password"):
        real = getattr(security, name)

        def watched(*args, _real=real, _name=name):
            seen.append((_name, len(open_writes)))
            return _real(*args)

        monkeypatch.setattr(security, name, watched)
    yield seen, seen_writes
    event.remove(database.engine, "begin", began)
    event.remove(database.engine, "commit", ended)
    event.remove(database.engine, "rollback", ended)


def _signed_in(app, account) -> TestClient:
    c = TestClient(app)
    r = c.post(LOGIN, json={"username": account.username, "password": account.password})
    assert r.status_code == 200, r.text
    c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    return c


def test_sign_ins_and_password_changes_hash_outside_the_write_turn(accounts_app, make_user, hashed_in_write):
    hashed_in_write, writes = hashed_in_write
    root_account = make_user("root", role="admin")
    alice = make_user("alice")
    hashed_in_write.clear()
    writes.clear()
    root = _signed_in(accounts_app, root_account)
    wrong = TestClient(accounts_app).post(LOGIN, json={"username": "alice", "password": "not her password"})
    assert wrong.status_code == 401
    nobody = TestClient(accounts_app).post(LOGIN, json={"username": "nobody", "password": "whatever it is"})
    assert nobody.status_code == 401
    created = root.post(
        "/api/v1/users", json={"username": "bob", "password": "another long password", "role": "experimenter"}
    )
    assert created.status_code == 201, created.text
    reset = root.post(f"/api/v1/users/{alice.id}/password", json={"password": "a brand new password"})
    assert reset.status_code == 204, reset.text
    alice.password = "a brand new password"
    browser = _signed_in(accounts_app, alice)
    changed = browser.post(
        "/api/v1/auth/password", json={"current_password": alice.password, "new_password": "yet another password"}
    )
    assert changed.status_code == 204, changed.text
    kinds = [name for name, _ in hashed_in_write]
    assert kinds.count("verify_password") >= 5 and kinds.count("hash_password") >= 3, hashed_in_write
    assert len(writes) >= 7  # each of those requests wrote (the watch sees write transactions)
    assert all(n == 0 for _, n in hashed_in_write), hashed_in_write
