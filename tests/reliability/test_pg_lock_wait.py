"""PostgreSQL: a write that waits for a row another transaction holds gives up after the busy
timeout and answers 503 with Retry-After (nothing stored), never a 500 or an unbounded wait."""

from __future__ import annotations

import threading

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, func, select, text

from app.config import Settings
from app.db import Database
from app.main import create_app
from app.responses.models import Response
from tests.conftest import make_user
from tests.sessions.helpers import current, make_session, run


@pytest.fixture
def pg_app(database_url, tmp_path):
    if not database_url.startswith("postgresql"):
        pytest.skip("PostgreSQL row locks (ASSISTLAB_TEST_DATABASE_URL)")
    settings = Settings(
        database_url=database_url,
        environment="test",
        data_dir=tmp_path / "data",
        secret_key="test-secret-key-" + "x" * 40,
        busy_timeout_s=1,
    )
    database = Database(settings.database_url, busy_timeout_s=settings.busy_timeout_s)
    yield create_app(settings, database=database), database
    database.dispose()


def test_an_answer_behind_a_held_row_lock_is_told_busy_then_stored_once_the_lock_goes(pg_app, database_url):
    app, database = pg_app
    secret = make_user(database, "locked-out", role="experimenter")
    other = create_engine(database_url)  # another process's connection, e.g. the CLI's
    with TestClient(app) as client:
        client.headers["Authorization"] = f"Bearer {secret}"
        session = make_session(client)
        _, trial = current(client, session["id"])
        run(client, trial["id"])
        answer = {"kind": "maneuverability", "value": 1}
        with other.connect() as conn:
            tx = conn.begin()
            conn.execute(text("SELECT id FROM trials WHERE id = :id FOR UPDATE"), {"id": trial["id"]})
            done = threading.Event()
            statuses = []

            def post():
                r = client.post(
                    f"/api/v1/trials/{trial['id']}/responses", json=answer, headers={"Idempotency-Key": "held"}
                )
                statuses.append(r)
                done.set()

            worker = threading.Thread(target=post)
            worker.start()
            # bounded: the request gives up by itself while the lock is still held (60 s: a hung
            # request, not a speed target)
            assert done.wait(60), "the write waited for the row lock without bound"
            tx.rollback()
        worker.join()
        (r,) = statuses
        assert r.status_code == 503, r.text
        assert r.headers.get("Retry-After") and r.json()["code"] == "busy"
        assert "nothing was stored" in r.json()["detail"]
        with database.unit_of_work(write=False) as db:
            assert db.scalar(select(func.count()).select_from(Response)) == 0
        retry = client.post(f"/api/v1/trials/{trial['id']}/responses", json=answer, headers={"Idempotency-Key": "held"})
        assert retry.status_code == 201, retry.text
    other.dispose()
