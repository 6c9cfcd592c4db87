"""Consistent backups while the server keeps writing, and restores.

SQLite: the online backup API (``sqlite3.Connection.backup``) copies a consistent snapshot
page by page while other connections go on writing. PostgreSQL: ``pg_dump`` in custom
format (one consistent snapshot) and ``pg_restore --clean``. A restore checks the backup
first (integrity, schema revision, audit chain), refuses while a server uses the
database, and keeps a safety copy of what it replaces. Backups are created 0600.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import sqlite3
import subprocess
from pathlib import Path

from sqlalchemy import Engine, create_engine, inspect
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session
from sqlalchemy.pool import NullPool

from app import storage
from app.audit.service import verify
from app.migrate import known_revision


class BackupError(RuntimeError):
    """A backup or restore could not be done; the message says why."""


def _sqlite_path(url: URL) -> Path:
    if not url.database or url.database == ":memory:":
        raise BackupError("an in-memory SQLite database cannot be backed up")
    return Path(url.database)


def _pg_env(url: URL) -> tuple[list[str], dict[str, str]]:
    args = [
        "--host",
        url.host or "127.0.0.1",
        "--port",
        str(url.port or 5432),
        "--username",
        url.username or "postgres",
    ]
    env = dict(os.environ)
    if url.password:
        env["PGPASSWORD"] = url.password  # never on the command line, where ps would show it
    return args, env


def backup(database_url: str, path: Path) -> Path:
    """Write a consistent copy of the database to ``path`` (atomically: temp file + rename)."""
    url = make_url(database_url)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.unlink(missing_ok=True)
    storage.create_private(tmp)  # the copy (and so the backup) is 0600, whatever the umask
    if url.get_backend_name() == "sqlite":
        source = sqlite3.connect(_sqlite_path(url), timeout=30)
        target = sqlite3.connect(tmp)
        try:
            source.backup(target, pages=1024)
            check = target.execute("PRAGMA integrity_check").fetchone()[0]
            if check != "ok":
                raise BackupError(f"the copy failed its integrity check: {check}")
        finally:
            target.close()
            source.close()
    elif url.get_backend_name() == "postgresql":
        if shutil.which("pg_dump") is None:
            raise BackupError("pg_dump is not installed (PostgreSQL client tools are needed)")
        args, env = _pg_env(url)
        proc = subprocess.run(
            ["pg_dump", *args, "--format=custom", "--file", str(tmp), url.database or "postgres"],
            env=env,
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            raise BackupError(f"pg_dump failed: {proc.stderr.strip()}")
    else:
        raise BackupError(f"backups of {url.get_backend_name()} databases are not supported")
    os.replace(tmp, path)
    return path


def _sqlite_readonly(path: Path) -> Engine:
    # immutable: nothing is written beside the backup (no -shm, no lock), nor into it
    uri = path.resolve().as_uri() + "?mode=ro&immutable=1"
    return create_engine("sqlite://", creator=lambda: sqlite3.connect(uri, uri=True, check_same_thread=False))


def _check_assistlab_database(engine: Engine, what: str) -> str:
    """Integrity, schema revision and audit chain of a database; returns its revision.

    Raises BackupError saying which check failed.
    """
    try:
        with engine.connect() as conn:
            if conn.dialect.name == "sqlite":
                integrity = conn.exec_driver_sql("PRAGMA integrity_check").scalar()
                if integrity != "ok":
                    raise BackupError(f"{what} failed its integrity check: {integrity}")
            tables = set(inspect(conn).get_table_names())
            if "alembic_version" not in tables or "audit_events" not in tables:
                raise BackupError(f"{what} is not an AssistLab database (it has no AssistLab schema); nothing restored")
            revision = conn.exec_driver_sql("SELECT version_num FROM alembic_version").scalar()
    except DBAPIError as exc:
        raise BackupError(f"{what} is not an SQLite database: {exc.orig}") from exc
    if revision is None or not known_revision(revision):
        raise BackupError(
            f"{what} has schema revision {revision!r}, which this version of AssistLab does not know "
            "(a backup of a newer version?); nothing restored"
        )
    with Session(engine) as db:
        report = verify(db)
    if not report.ok:
        raise BackupError(
            f"{what}: its audit chain is broken at "
            f"{'an unsealed event' if report.broken_seq is None else f'event {report.broken_seq}'} "
            f"({report.reason}); nothing restored"
        )
    return revision


def _safety_copy_path(database_path_or_name: str, directory: Path) -> Path:
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
    return directory / f"{Path(database_path_or_name).name}.before-restore-{stamp}.bak"


def restore(database_url: str, path: Path) -> Path | None:
    """Replace the database's contents with the backup at ``path``, once it has been checked.

    Nothing is changed (BackupError says why) unless the file is a sound AssistLab
    database: it exists, passes SQLite's integrity check (or is a pg_dump archive), has
    the AssistLab schema at a revision this version knows, and its audit chain verifies.
    It is refused while a server uses the database. Before the database is replaced a
    safety copy of it is written beside it (``<name>.before-restore-<UTC time>.bak``, 0600);
    its path is returned (None when there was no database to keep).
    """
    url = make_url(database_url)
    path = Path(path)
    if not path.exists():
        raise BackupError(f"no backup at {path}")
    if url.get_backend_name() == "sqlite":
        return _restore_sqlite(database_url, url, path)
    if url.get_backend_name() == "postgresql":
        return _restore_postgresql(database_url, url, path)
    raise BackupError(f"restores of {url.get_backend_name()} databases are not supported")


def _restore_sqlite(database_url: str, url: URL, path: Path) -> Path | None:
    target_path = _sqlite_path(url)
    source_engine = _sqlite_readonly(path)
    try:
        with storage.exclusive(database_url):
            _check_assistlab_database(source_engine, f"{path}")
            safety = None
            if target_path.exists() and target_path.stat().st_size > 0:
                safety = backup(database_url, _safety_copy_path(str(target_path), target_path.parent))
            storage.create_private(target_path)
            source = sqlite3.connect(path.resolve().as_uri() + "?mode=ro&immutable=1", uri=True)
            target = sqlite3.connect(target_path, timeout=30)
            try:
                source.backup(target)
            finally:
                target.close()
                source.close()
            return safety
    except storage.InUse as exc:
        raise BackupError(f"{exc}: stop the server before restoring; nothing restored") from exc
    finally:
        source_engine.dispose()


def _pg_in_use(database_url: str) -> int:
    engine = create_engine(database_url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            return conn.exec_driver_sql(
                "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() AND pid <> pg_backend_pid()"
            ).scalar_one()
    finally:
        engine.dispose()


def _pg_restore(url: URL, path: Path) -> subprocess.CompletedProcess:
    args, env = _pg_env(url)
    return subprocess.run(
        [
            "pg_restore",
            *args,
            "--clean",
            "--if-exists",
            "--no-owner",
            "--single-transaction",
            "--dbname",
            url.database or "postgres",
            str(path),
        ],
        env=env,
        capture_output=True,
        text=True,
    )


def _restore_postgresql(database_url: str, url: URL, path: Path) -> Path | None:
    if shutil.which("pg_restore") is None:
        raise BackupError("pg_restore is not installed (PostgreSQL client tools are needed)")
    listing = subprocess.run(["pg_restore", "--list", str(path)], capture_output=True, text=True)
    if listing.returncode != 0:
        raise BackupError(f"{path} is not a pg_dump archive: {listing.stderr.strip()}; nothing restored")
    if "TABLE DATA public alembic_version" not in listing.stdout or " audit_events " not in listing.stdout:
        raise BackupError(f"{path} is not an AssistLab backup (it has no AssistLab schema); nothing restored")
    others = _pg_in_use(database_url)
    if others:
        raise BackupError(
            f"{others} other connection(s) use the database: stop the server before restoring; nothing restored"
        )
    safety = backup(database_url, _safety_copy_path(url.database or "postgres", path.parent))
    proc = _pg_restore(url, path)
    if proc.returncode != 0:
        raise BackupError(f"pg_restore failed: {proc.stderr.strip()} (the database is as it was)")
    engine = create_engine(database_url, poolclass=NullPool)
    try:
        _check_assistlab_database(engine, f"{path}")
    except BackupError as exc:
        # The archive's contents do not hold up: put the database back as it was.
        back = _pg_restore(url, safety)
        state = "the database is as it was" if back.returncode == 0 else f"putting it back failed: {back.stderr}"
        raise BackupError(f"{exc} ({state}; the safety copy is {safety})") from exc
    finally:
        engine.dispose()
    return safety
