"""`assistlab backup` takes a consistent copy while writes go on; `restore` brings it back."""

from __future__ import annotations

import os
import sqlite3
import stat
import subprocess
import sys
import threading

import pytest
from sqlalchemy import func, select

from app.audit.models import AuditEvent
from app.audit.service import verify
from app.backup import BackupError, backup, restore
from app.db import Database
from app.storage import sqlite_file
from app.subjects import service as subjects
from app.subjects.models import Subject
from app.subjects.schemas import Consent, SubjectCreate


def test_backup_under_load_restores_consistent(database, database_url, make_database_url, tmp_path):
    stop = threading.Event()
    written = []

    def writer():
        n = 0
        while not stop.is_set() and n < 2000:
            with database.unit_of_work() as db:
                subjects.create_subject(db, SubjectCreate(code=f"L{n}", consent=Consent(by="test")), actor="load")
            written.append(n)
            n += 1

    thread = threading.Thread(target=writer)
    thread.start()
    try:
        while len(written) < 20:
            stop.wait(0.01)
        path = backup(database_url, tmp_path / "snap.bak")
    finally:
        stop.set()
        thread.join()
    assert len(written) > 20

    target_url = make_database_url()
    restore(target_url, path)
    target = Database(target_url)
    try:
        with target.unit_of_work(write=False) as db:
            n_subjects = db.scalar(select(func.count()).select_from(Subject))
            n_events = db.scalar(select(func.count()).where(AuditEvent.action == "subject.create"))
            report = verify(db)
        # a consistent snapshot: every subject has its audit event and the chain is whole
        assert 0 < n_subjects <= len(written) and n_subjects == n_events
        assert report.ok, report
        if target.is_sqlite:
            with target.engine.connect() as conn:
                assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
    finally:
        target.dispose()


def test_restore_rejects_a_file_that_is_not_a_backup(database_url, tmp_path):
    bogus = tmp_path / "not-a-backup.bak"
    bogus.write_bytes(b"hello")
    with pytest.raises(BackupError, match="backup|pg_restore"):
        restore(database_url, bogus)
    with pytest.raises(BackupError, match="no backup"):
        restore(database_url, tmp_path / "missing.bak")


# -- restore checks the backup first, keeps a safety copy, refuses while a server runs -------------


def _subject_codes(database) -> list[str]:
    with database.unit_of_work(write=False) as db:
        return sorted(db.scalars(select(Subject.code)))


def _with_subjects(database, *codes):
    with database.unit_of_work() as db:
        for code in codes:
            subjects.create_subject(db, SubjectCreate(code=code, consent=Consent(by="test")), actor="test")


sqlite_only = pytest.mark.skipif(
    os.environ.get("ASSISTLAB_TEST_DATABASE_URL") is not None, reason="SQLite files (PostgreSQL: pg_restore)"
)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("kind", ["empty", "unrelated", "partial"])
def test_restore_from_an_empty_or_unrelated_file_leaves_the_database_alone(database, database_url, tmp_path, kind):
    _with_subjects(database, "KEEP1", "KEEP2")
    bad = tmp_path / "bad.bak"
    if kind == "empty":
        bad.write_bytes(b"")
    elif kind == "partial":  # what a killed backup leaves: a 0-byte .partial
        bad = tmp_path / "snap.bak.partial"
        bad.write_bytes(b"")
    else:
        other = sqlite3.connect(bad)
        other.execute("CREATE TABLE notes (x TEXT)")
        other.execute("INSERT INTO notes VALUES ('hello')")
        other.commit()
        other.close()
    with pytest.raises(BackupError, match="not an AssistLab|not a pg_dump archive"):
        restore(database_url, bad)
    assert _subject_codes(database) == ["KEEP1", "KEEP2"]


@sqlite_only
def test_restore_refuses_a_backup_whose_audit_chain_is_broken_or_whose_revision_is_unknown(
    database, database_url, tmp_path
):
    _with_subjects(database, "OLD1")
    path = backup(database_url, tmp_path / "snap.bak")
    _with_subjects(database, "NEW1")
    tampered = tmp_path / "tampered.bak"
    tampered.write_bytes(path.read_bytes())
    conn = sqlite3.connect(tampered)
    conn.execute("UPDATE audit_events SET actor = 'mallory' WHERE seq = 1")
    conn.commit()
    conn.close()
    with pytest.raises(BackupError, match="audit chain is broken at event 1"):
        restore(database_url, tampered)
    future = tmp_path / "future.bak"
    future.write_bytes(path.read_bytes())
    conn = sqlite3.connect(future)
    conn.execute("UPDATE alembic_version SET version_num = '9999_from_a_newer_version'")
    conn.commit()
    conn.close()
    with pytest.raises(BackupError, match="schema revision '9999_from_a_newer_version'"):
        restore(database_url, future)
    assert _subject_codes(database) == ["NEW1", "OLD1"]
    # the sound backup restores, and what it replaced is kept, owner-only
    safety = restore(database_url, path)
    assert _subject_codes(database) == ["OLD1"]
    assert safety is not None and safety.exists() and _mode(safety) == 0o600
    kept = Database(f"sqlite:///{safety}")
    try:
        assert _subject_codes(kept) == ["NEW1", "OLD1"]
    finally:
        kept.dispose()


@sqlite_only
def test_restore_refuses_while_a_server_uses_the_database(app, database, database_url, tmp_path):
    from fastapi.testclient import TestClient

    _with_subjects(database, "S1")
    path = backup(database_url, tmp_path / "snap.bak")
    _with_subjects(database, "S2")
    with TestClient(app):  # the server's lifespan is running
        with pytest.raises(BackupError, match="a server is using"):
            restore(database_url, path)
    assert _subject_codes(database) == ["S1", "S2"]
    restore(database_url, path)  # the server has stopped
    assert _subject_codes(database) == ["S1"]


@sqlite_only
def test_the_database_its_wal_and_backups_are_created_owner_only(settings, tmp_path):
    from fastapi.testclient import TestClient

    from app.main import create_app

    fresh = settings.model_copy(update={"database_url": f"sqlite:///{tmp_path / 'new' / 'lab.db'}"})
    from app.migrate import upgrade

    old_umask = os.umask(0o022)
    try:
        upgrade(fresh.database_url)
        app = create_app(fresh)
        with TestClient(app) as c:
            r = c.get("/healthz")
            assert r.status_code == 200
            with app.state.database.unit_of_work() as db:  # a write: the WAL exists now
                subjects.create_subject(db, SubjectCreate(code="W1", consent=Consent(by="test")), actor="test")
            db_path = sqlite_file(fresh.database_url)
            for name in (db_path, db_path.with_name("lab.db-wal"), db_path.with_name("lab.db-shm")):
                assert name.exists() and _mode(name) == 0o600, (name, oct(_mode(name)))
            path = backup(fresh.database_url, tmp_path / "backups" / "lab.bak")
            assert _mode(path) == 0o600
        app.state.database.dispose()
    finally:
        os.umask(old_umask)


def test_cli_restore_of_an_empty_file_exits_nonzero_and_keeps_the_data(database, database_url, tmp_path):
    _with_subjects(database, "CLI1")
    empty = tmp_path / "empty.bak"
    empty.write_bytes(b"")
    env = {**os.environ, "ASSISTLAB_DATABASE_URL": database_url, "ASSISTLAB_DATA_DIR": str(tmp_path / "data")}
    env["ASSISTLAB_ENVIRONMENT"] = "test"
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "restore", str(empty)], capture_output=True, text=True, env=env, timeout=120
    )
    assert r.returncode != 0 and "nothing restored" in r.stderr, (r.returncode, r.stdout, r.stderr)
    assert _subject_codes(database) == ["CLI1"]
