"""The files of an SQLite database: created owner-only, and the lock that says a server uses it.

A database holds subjects' data and password hashes: it, its WAL and shared-memory
files (SQLite gives those the database file's mode) and every backup are created 0600,
whatever the umask. A server process holds a shared lock on ``<database>-serving.lock``
while it runs; ``assistlab restore`` takes it exclusively, so it refuses while any server
uses the database and no server starts in the middle of a restore.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy.engine import make_url

PRIVATE = 0o600


def sqlite_file(database_url: str) -> Path | None:
    """The file of an SQLite database URL; None for PostgreSQL, memory or a URI filename."""
    url = make_url(database_url)
    if url.get_backend_name() != "sqlite" or not url.database or url.database == ":memory:":
        return None
    if url.database.startswith("file:"):
        return None
    return Path(url.database)


def create_private(path: Path) -> None:
    """Create ``path`` empty with mode 0600 if it does not exist (an existing file is left alone)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE)
    except FileExistsError:
        return
    os.close(fd)


def ensure_private_database(database_url: str) -> None:
    """Before SQLite first opens the database: create its file 0600 (an empty file is an
    empty database to SQLite; its -wal and -shm files then get the same mode)."""
    path = sqlite_file(database_url)
    if path is not None:
        create_private(path)


def _serving_lock_path(path: Path) -> Path:
    return path.with_name(path.name + "-serving.lock")


@contextmanager
def serving(database_url: str) -> Iterator[None]:
    """Held by each server process while it runs (a shared lock; waits for a restore to end)."""
    path = sqlite_file(database_url)
    if path is None:
        yield
        return
    create_private(path)
    fd = os.open(_serving_lock_path(path), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, PRIVATE)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)


class InUse(RuntimeError):
    """A server is using the database."""


@contextmanager
def exclusive(database_url: str) -> Iterator[None]:
    """No server uses the SQLite database while this is held; `InUse` if one does now."""
    path = sqlite_file(database_url)
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(_serving_lock_path(path), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, PRIVATE)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InUse(f"a server is using {path}") from None
        yield
    finally:
        os.close(fd)
