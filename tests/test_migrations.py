"""Alembic is the only source of the schema: models and migrations agree on both backends."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from app.migrate import current_heads
from app.models import metadata


def test_upgrade_head_gives_every_table_and_no_autogenerate_diff(database_url):
    engine = create_engine(database_url)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True, "render_as_batch": True})
            assert ctx.get_current_revision() in current_heads()
            diff = compare_metadata(ctx, metadata)
            assert diff == [], f"models and migrations disagree: {diff}"
            tables = set(inspect(conn).get_table_names())
        assert set(metadata.tables) <= tables
    finally:
        engine.dispose()


def test_upgrade_on_an_empty_database(tmp_path):
    """`assistlab migrate` on a new SQLite file (the PostgreSQL pass builds its template the same way)."""
    from app.migrate import upgrade

    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    upgrade(url)
    upgrade(url)  # idempotent
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            assert MigrationContext.configure(conn).get_current_revision() in current_heads()
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    finally:
        engine.dispose()


def test_sqlite_connections_are_configured(database):
    if not database.is_sqlite:
        pytest.skip("SQLite's connection pragmas")
    with database.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 10_000


def test_writers_take_the_lock_at_begin(database):
    """Two write sessions on SQLite: the second BEGIN IMMEDIATE waits (busy), it does not
    start a deferred transaction that would fail later on upgrade."""
    if not database.is_sqlite:
        pytest.skip("SQLite's write lock; PostgreSQL has row locks")
    import sqlite3

    from sqlalchemy import text

    first = database.session(write=True)
    first.execute(text("SELECT 1"))
    raw = sqlite3.connect(database.engine.url.database, timeout=0.1, isolation_level=None)
    try:
        try:
            raw.execute("BEGIN IMMEDIATE")
            locked = False
        except sqlite3.OperationalError as exc:
            locked = "locked" in str(exc)
        assert locked, "a write session should hold the write lock from BEGIN"
        reader = database.session(write=False)
        assert reader.execute(text("SELECT count(*) FROM users")).scalar() == 0  # readers are not blocked
        reader.close()
    finally:
        raw.close()
        first.rollback()
        first.close()


def test_existing_data_migrates_to_members_and_registrars(tmp_path):
    """0003_sec: an experiment's creator (by username) becomes its owner; a subject's registrar
    comes from the audit log; experiments made by the CLI or the demo get no owner."""
    from sqlalchemy import text

    from app.migrate import upgrade

    url = f"sqlite:///{tmp_path / 'old.db'}"
    upgrade(url, "0002")
    engine = create_engine(url)
    now = "2026-01-01 00:00:00.000000"
    protocol = '{"schema_version": 1}'
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO users (id, username, password_hash, role, active, created_at) VALUES "
                "(1, 'alice', 'x', 'experimenter', 1, :now), (2, 'bob', 'x', 'experimenter', 1, :now)"
            ),
            {"now": now},
        )
        for eid, name, by in ((1, "A", "alice"), (2, "B", "bob"), (3, "C", "cli")):
            conn.execute(
                text(
                    "INSERT INTO experiments (id, name, description, protocol, protocol_sha256, status, created_by,"
                    " created_at, updated_at) VALUES (:id, :name, '', :p, 'h', 'draft', :by, :now, :now)"
                ),
                {"id": eid, "name": name, "p": protocol, "by": by, "now": now},
            )
        conn.execute(
            text("INSERT INTO subjects (id, code, notes, created_at, updated_at) VALUES (7, 'S07', '', :now, :now)"),
            {"now": now},
        )
        conn.execute(
            text(
                "INSERT INTO audit_events (seq, at, actor, action, entity, entity_id, prev_hash, hash) VALUES "
                "(1, :now, 'bob', 'subject.create', 'subject', '7', 'p', 'h1')"
            ),
            {"now": now},
        )
    upgrade(url)
    with engine.connect() as conn:
        members = conn.execute(text("SELECT experiment_id, user_id, role FROM experiment_members ORDER BY 1")).all()
        registered_by = conn.execute(text("SELECT registered_by FROM subjects WHERE id = 7")).scalar()
        scope = conn.execute(text("SELECT count(*) FROM api_tokens WHERE scope <> 'write'")).scalar()
    engine.dispose()
    assert [tuple(m) for m in members] == [(1, 1, "owner"), (2, 2, "owner")]
    assert registered_by == 2 and scope == 0
