"""Engine, sessions and the one transaction boundary, on SQLite (WAL, BEGIN IMMEDIATE) or PostgreSQL."""

from __future__ import annotations

import datetime as dt
import fcntl
import os
import threading
import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import JSON, DateTime, Engine, MetaData, create_engine, event
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import make_url
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker
from sqlalchemy.types import TypeDecorator

from app.errors import ServiceBusy

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

# How long a writer waits for its turn before it is told busy (503); ASSISTLAB_BUSY_TIMEOUT_S.
SQLITE_BUSY_TIMEOUT_MS = 10_000
# A request holds at most one pooled connection at a time, and never while it waits for
# a thread or another connection (`app.auth.deps._auth_read`). On SQLite, where a
# connection costs a file descriptor, the pool also has one for every thread of the
# request thread pool (anyio's default of 40, which `assistlab serve` keeps) and a few
# for the background threads (trial runs, the lost-run watchdog, dry runs, the outcome
# spool), so no thread ever waits for a connection.
REQUEST_THREADS = 40
BACKGROUND_CONNECTIONS = 10
# While another process holds the writers' turn, a writer retries its lock every 1 ms at
# first, then at most every 10 ms, until the busy timeout.
_FLOCK_FIRST_PAUSE_S = 0.001
_FLOCK_MAX_PAUSE_S = 0.010


class Base(DeclarativeBase):
    """Declarative base of every model; Alembic migrations are generated against it."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)


JSONType = JSON().with_variant(JSONB(), "postgresql")


class UTCDateTime(TypeDecorator):
    """Timezone-aware UTC datetimes on both backends (SQLite stores them naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTCDateTime column")
        return value.astimezone(dt.UTC)

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)


def utcnow() -> dt.datetime:
    """Now, as an aware UTC datetime."""
    return dt.datetime.now(dt.UTC)


class WriterGate:
    """Writers of one SQLite file take turns here before ``BEGIN IMMEDIATE``.

    SQLite's own busy handler polls: a writer that finds the lock taken sleeps 1, 2, 5,
    … up to 100 ms between tries, and a newcomer can take the lock while it sleeps, so
    under steady writes a request can wait a second or more behind transactions of a few
    milliseconds. Here a writer waits its turn in order instead: on a lock of its
    process (threads; the holder's end wakes the next at once), then on an exclusive
    ``flock`` of ``<database>-writer.lock`` (processes: uvicorn's workers, the CLI, the
    rig's jobs), retried every few milliseconds (see `acquire`). The busy timeout bounds
    the whole wait, then the writer is told busy (503). SQLite's lock stays the real
    guarantee for any writer that does not come through here (the sqlite3 shell, an
    older AssistLab).
    """

    def __init__(self, path: Path, timeout_s: float):
        self.path = path.with_name(path.name + "-writer.lock")
        self.timeout_s = timeout_s
        self._threads = threading.Lock()
        self._fd: int | None = None
        self._pid = os.getpid()

    def _file(self) -> int:
        # a forked worker must not share the parent's open file description: flock
        # locks belong to it, so parent and child would never exclude each other
        if self._fd is None or self._pid != os.getpid():
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
            self._pid = os.getpid()
        return self._fd

    def acquire(self) -> None:
        """Take the write turn, or `ServiceBusy` (503) once the busy timeout has passed.

        The timeout bounds the whole wait, for the other threads of this process and for
        other processes alike: a write that waited longer would commit after its client
        had given up, and a retried non-idempotent write would be stored twice.
        """
        deadline = time.monotonic() + self.timeout_s
        if not self._threads.acquire(timeout=self.timeout_s):
            raise self._busy()
        try:
            fd = self._file()
            pause = _FLOCK_FIRST_PAUSE_S
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    return
                except BlockingIOError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise self._busy() from None
                    # another process holds the turn: poll, as no flock call takes a timeout
                    time.sleep(min(pause, left))
                    pause = min(pause * 2, _FLOCK_MAX_PAUSE_S)
        except BaseException:
            self._threads.release()
            raise

    def _busy(self) -> ServiceBusy:
        return ServiceBusy(
            f"the database is busy: no write turn within {self.timeout_s:g} s; nothing was stored, retry the request"
        )

    def release(self) -> None:
        try:
            if self._fd is not None and self._pid == os.getpid():
                fcntl.flock(self._fd, fcntl.LOCK_UN)
        finally:
            self._threads.release()

    def close(self) -> None:
        """Close the lock file (`Database.dispose`); a later write opens it again."""
        if not self._threads.acquire(timeout=self.timeout_s):
            return  # a transaction is still open here: leave its lock file alone
        try:
            if self._fd is not None and self._pid == os.getpid():
                os.close(self._fd)
            self._fd = None
        finally:
            self._threads.release()


def _configure_sqlite(engine: Engine, gate: WriterGate | None, busy_timeout_ms: int) -> None:
    # pysqlite's own transaction handling defers BEGIN and breaks SAVEPOINTs; SQLAlchemy's
    # documented recipe: switch it off and emit BEGIN ourselves. Writers take the lock up
    # front (BEGIN IMMEDIATE) so two writers never deadlock upgrading a read lock; readers
    # use a deferred BEGIN and run beside them under WAL.
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record):
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={busy_timeout_ms}")
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):
        if not conn.get_execution_options().get("assistlab_write", False):
            conn.exec_driver_sql("BEGIN")
            return
        if gate is None:
            conn.exec_driver_sql("BEGIN IMMEDIATE")
            return
        if not conn.info.get("assistlab_gate"):  # a second transaction on one checkout keeps its turn
            gate.acquire()
            conn.info["assistlab_gate"] = True
        try:
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        except BaseException:
            conn.info.pop("assistlab_gate", None)
            gate.release()
            raise

    if gate is not None:
        # The turn ends when the connection goes back to the pool: after the DBAPI
        # COMMIT or ROLLBACK has run (the engine's "commit" event fires before it).
        @event.listens_for(engine, "checkin")
        def _end(_dbapi_connection, record):
            if record is not None and record.info.pop("assistlab_gate", False):
                gate.release()


_GATES: weakref.WeakKeyDictionary[Engine, WriterGate] = weakref.WeakKeyDictionary()


def writer_gate(engine: Engine) -> WriterGate | None:
    """The `WriterGate` of an SQLite file engine (None on PostgreSQL and in memory)."""
    return _GATES.get(engine)


def make_engine(url: str, *, busy_timeout_s: float = SQLITE_BUSY_TIMEOUT_MS / 1000) -> Engine:
    """Create the engine for ``url``; SQLite files get their directory created."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        on_disk = bool(parsed.database) and parsed.database != ":memory:"
        if on_disk:
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            url,
            connect_args={"timeout": busy_timeout_s, "check_same_thread": False},
            pool_size=REQUEST_THREADS,
            max_overflow=BACKGROUND_CONNECTIONS,
        )
        plain_path = on_disk and not parsed.database.startswith("file:")  # not a URI filename
        gate = WriterGate(Path(parsed.database), busy_timeout_s) if plain_path else None
        _configure_sqlite(engine, gate, round(busy_timeout_s * 1000))
        if gate is not None:
            _GATES[engine] = gate
        return engine
    # A statement that waits for a lock another transaction holds (a row FOR UPDATE by a
    # CLI process, a table lock) gives up after the busy timeout, as SQLite's writers do:
    # the request answers 503 (app.error_handlers) instead of waiting without bound.
    connect_args = {}
    if parsed.get_backend_name() == "postgresql":
        connect_args["options"] = f"-c lock_timeout={max(1, round(busy_timeout_s * 1000))}"
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=10, connect_args=connect_args)


class Database:
    """The engine plus two session factories: read (deferred) and write (immediate)."""

    def __init__(self, url: str, *, busy_timeout_s: float = SQLITE_BUSY_TIMEOUT_MS / 1000):
        self.url = url
        self.engine = make_engine(url, busy_timeout_s=busy_timeout_s)
        self.is_sqlite = self.engine.dialect.name == "sqlite"
        self._read = sessionmaker(bind=self.engine, expire_on_commit=False)
        self._write = sessionmaker(
            bind=self.engine.execution_options(assistlab_write=True),
            expire_on_commit=False,
            info={"write": True},
        )

    def session(self, *, write: bool) -> Session:
        """A new ORM session; ``write`` takes the SQLite write lock at BEGIN."""
        return (self._write if write else self._read)()

    @contextmanager
    def unit_of_work(self, *, write: bool = True) -> Iterator[Session]:
        """One transaction: commit when the block ends, roll back if it raises.

        Used by the CLI and by background jobs; requests get the same through
        ``app.deps.get_db``. Services never commit.
        """
        session = self.session(write=write)
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    def dispose(self) -> None:
        self.engine.dispose()
        gate = writer_gate(self.engine)
        if gate is not None:
            gate.close()


def after_commit(session: Session, callback) -> None:
    """Run ``callback()`` once the session's current transaction has committed.

    Used to start work (a trial run) that must only begin when the state change that
    allows it is durable.
    """
    session.info.setdefault("after_commit", []).append(callback)


@event.listens_for(Session, "after_commit")
def _run_after_commit(session: Session) -> None:
    callbacks = session.info.pop("after_commit", [])
    for callback in callbacks:
        callback()


@event.listens_for(Session, "after_rollback")
def _drop_after_commit(session: Session) -> None:
    session.info.pop("after_commit", None)
