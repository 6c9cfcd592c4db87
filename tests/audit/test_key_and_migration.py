"""The audit key lives outside the database; existing unkeyed chains migrate to the keyed one."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import stat
import uuid

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from app.audit.service import record, seal_pending, verify
from app.config import InsecureSettings, Settings
from app.db import Database
from app.migrate import upgrade


def test_the_key_file_is_created_once_and_private(tmp_path, monkeypatch):
    monkeypatch.delenv("ASSISTLAB_AUDIT_KEY", raising=False)
    settings = Settings(data_dir=tmp_path / "data")
    key = settings.resolved_audit_key()
    path = tmp_path / "data" / "audit_key"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(key) == 64
    assert Settings(data_dir=tmp_path / "data").resolved_audit_key() == key  # read, not regenerated


def test_the_environment_key_wins_and_must_be_long(tmp_path, monkeypatch):
    monkeypatch.setenv("ASSISTLAB_AUDIT_KEY", "e" * 40)
    assert Settings(data_dir=tmp_path).resolved_audit_key() == b"e" * 40
    assert not (tmp_path / "audit_key").exists()
    monkeypatch.setenv("ASSISTLAB_AUDIT_KEY", "short")
    with pytest.raises(InsecureSettings, match="at least 32"):
        Settings(data_dir=tmp_path).resolved_audit_key()


def _old_event(seq, prev, actor, action):
    """An event of the unkeyed SHA-256 chain, hashed as the old code did."""
    at = dt.datetime(2026, 1, 1, 0, 0, seq, tzinfo=dt.UTC)
    payload = {
        "seq": seq,
        "at": at.isoformat(timespec="microseconds"),
        "actor": actor,
        "action": action,
        "entity": "subject",
        "entity_id": str(seq),
        "before": None,
        "after": {"code": f"S{seq}"},
        "prev_hash": prev,
        "note": None,
    }
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return {**payload, "at": at, "after": json.dumps(payload["after"]), "hash": digest}


@pytest.fixture(params=["sqlite", "postgresql"])
def fresh_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'old.db'}"
        return
    pg = os.environ.get("ASSISTLAB_TEST_DATABASE_URL")
    if not pg:
        pytest.skip("PostgreSQL pass only (ASSISTLAB_TEST_DATABASE_URL)")
    base = make_url(pg)
    name = f"al_mig_{uuid.uuid4().hex[:8]}"
    admin = create_engine(base.set(database="postgres"), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    yield base.set(database=name).render_as_string(hide_password=False)
    with admin.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.mark.parametrize("tamper", [False, True])
def test_an_existing_chain_migrates_and_says_whether_it_was_whole(fresh_url, tamper):
    upgrade(fresh_url, "0003_sec")
    events, prev = [], "0" * 64
    for seq, actor in enumerate(("alice", "bob", "carol"), start=1):
        events.append(_old_event(seq, prev, actor, "subject.create"))
        prev = events[-1]["hash"]
    if tamper:
        events[1]["actor"] = "mallory"  # edited without recomputing: the old chain was broken
    engine = create_engine(fresh_url)
    with engine.begin() as conn:
        for e in events:
            e = {**e, "at": e["at"].isoformat(sep=" ")} if fresh_url.startswith("sqlite") else e
            conn.execute(
                text(
                    "INSERT INTO audit_events (seq, at, actor, action, entity, entity_id, before, after, prev_hash,"
                    " hash, note) VALUES (:seq, :at, :actor, :action, :entity, :entity_id, NULL, :after,"
                    " :prev_hash, :hash, NULL)"
                ),
                e,
            )
    engine.dispose()
    upgrade(fresh_url)
    database = Database(fresh_url)
    try:
        with database.unit_of_work(write=False) as db:
            report = verify(db)
            rows = db.execute(text("SELECT seq, actor, action, note FROM audit_events ORDER BY seq")).all()
        assert report.ok and report.checked == 4 and report.pending == 0
        assert [r.actor for r in rows] == ["alice", "mallory" if tamper else "bob", "carol", "system"]
        assert rows[-1].action == "audit.rekey"
        assert ("BROKEN: event 2's content did not match its hash" in rows[-1].note) == tamper
        assert ("whole" in rows[-1].note) != tamper
        with database.unit_of_work(write=True) as db:  # the chain continues after the migrated events
            record(db, actor="dave", action="subject.create", entity="subject", entity_id=9)
        with database.unit_of_work(write=True) as db:
            seal_pending(db)
        with database.unit_of_work(write=False) as db:
            report = verify(db)
        assert report.ok and report.head == 5
    finally:
        database.dispose()
