"""`assistlab backup` takes a consistent copy while writes go on; `restore` brings it back."""

from __future__ import annotations

import threading

from sqlalchemy import func, select

from app.audit.models import AuditEvent
from app.audit.service import verify
from app.backup import BackupError, backup, restore
from app.db import Database
from app.subjects import service as subjects
from app.subjects.models import Subject
from app.subjects.schemas import SubjectCreate


def test_backup_under_load_restores_consistent(database, database_url, make_database_url, tmp_path):
    stop = threading.Event()
    written = []

    def writer():
        n = 0
        while not stop.is_set() and n < 2000:
            with database.unit_of_work() as db:
                subjects.create_subject(db, SubjectCreate(code=f"L{n}"), actor="load")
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
    try:
        restore(database_url, bogus)
    except BackupError as exc:
        assert "backup" in str(exc) or "pg_restore" in str(exc)
    else:
        raise AssertionError("a bogus file was restored")
    try:
        restore(database_url, tmp_path / "missing.bak")
    except BackupError as exc:
        assert "no backup" in str(exc)
