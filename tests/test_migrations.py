"""Alembic is the only source of the schema: models and migrations agree on both backends."""

from __future__ import annotations

import datetime as dt
import json
import os
import sqlite3
import uuid

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect, literal, select, text
from sqlalchemy.exc import OperationalError

from app.db import UTCDateTime
from app.migrate import current_heads, upgrade
from app.models import metadata
from tests.conftest import make_user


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


def test_connections_are_configured(database):
    """SQLite: foreign keys on, a busy timeout. PostgreSQL: read committed (the row locks
    of the services do the serialising), and aware UTC datetimes whatever the server's zone."""
    with database.engine.connect() as conn:
        if database.is_sqlite:
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 10_000
            return
        assert conn.exec_driver_sql("SHOW default_transaction_isolation").scalar() == "read committed"
        conn.exec_driver_sql("SET TIME ZONE 'Asia/Tokyo'")
        at = dt.datetime(2026, 12, 17, 20, 0, 0, 123456, tzinfo=dt.UTC)
        stored = conn.execute(
            select(literal(at, UTCDateTime()).label("at")).select_from(text("(SELECT 1) AS one"))
        ).scalar()
        assert stored == at and stored.utcoffset() == dt.timedelta(0)
    assert database.engine.pool._pre_ping  # a connection dropped by a restarted server is replaced


def test_writers_take_the_lock_at_begin(database):
    """SQLite: the second BEGIN IMMEDIATE waits (busy), it does not start a deferred
    transaction that would fail later on upgrade. PostgreSQL: a writer's row lock
    (the services' ``for_update``) makes a second writer of that row wait, never a reader."""
    make_user(database, "lock-owner")
    first = database.session(write=True)
    try:
        if database.is_sqlite:
            first.execute(text("SELECT 1"))
            raw = sqlite3.connect(database.engine.url.database, timeout=0.1, isolation_level=None)
            try:
                with pytest.raises(sqlite3.OperationalError, match="locked"):
                    raw.execute("BEGIN IMMEDIATE")
            finally:
                raw.close()
        else:
            first.execute(text("SELECT id FROM users WHERE username = 'lock-owner' FOR UPDATE"))
            second = database.session(write=True)
            try:
                with pytest.raises(OperationalError, match="could not obtain lock"):
                    second.execute(text("SELECT id FROM users WHERE username = 'lock-owner' FOR UPDATE NOWAIT"))
            finally:
                second.rollback()
                second.close()
        reader = database.session(write=False)
        assert reader.execute(text("SELECT count(*) FROM users")).scalar() == 1  # readers are not blocked
        reader.close()
    finally:
        first.rollback()
        first.close()


@pytest.fixture
def empty_database_url(_template, tmp_path):
    """A new, empty database on the backend of this run (for upgrades from old revisions)."""
    kind, base, _name, admin = _template
    if kind == "sqlite":
        yield f"sqlite:///{tmp_path / 'old.db'}"
        return
    name = f"al_m_{os.getpid()}_{uuid.uuid4().hex[:6]}"
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    yield base.set(database=name).render_as_string(hide_password=False)
    with admin.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))


NOW = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
PROTOCOL = '{"schema_version": 1}'


def _insert(conn, sql: str, **params) -> None:
    conn.execute(text(sql), {"now": NOW, **params})


def _experiment(conn, eid: int, name: str, by: str) -> None:
    _insert(
        conn,
        "INSERT INTO experiments (id, name, description, protocol, protocol_sha256, status, created_by,"
        " created_at, updated_at) VALUES (:id, :name, '', :p, 'h', 'draft', :by, :now, :now)",
        id=eid,
        name=name,
        p=PROTOCOL,
        by=by,
    )


def test_existing_data_migrates_to_members_and_registrars(empty_database_url):
    """0003_sec: an experiment's creator (by username) becomes its owner; a subject's registrar
    comes from the audit log; experiments made by the CLI or the demo get no owner."""
    url = empty_database_url
    upgrade(url, "0002")
    engine = create_engine(url)
    with engine.begin() as conn:
        _insert(
            conn,
            "INSERT INTO users (id, username, password_hash, role, active, created_at) VALUES "
            "(1, 'alice', 'x', 'experimenter', :t, :now), (2, 'bob', 'x', 'experimenter', :t, :now)",
            t=True,
        )
        for eid, name, by in ((1, "A", "alice"), (2, "B", "bob"), (3, "C", "cli")):
            _experiment(conn, eid, name, by)
        _insert(
            conn, "INSERT INTO subjects (id, code, notes, created_at, updated_at) VALUES (7, 'S07', '', :now, :now)"
        )
        _insert(
            conn,
            "INSERT INTO audit_events (seq, at, actor, action, entity, entity_id, prev_hash, hash) VALUES "
            "(1, :now, 'bob', 'subject.create', 'subject', '7', 'p', 'h1')",
        )
    upgrade(url)
    with engine.connect() as conn:
        members = conn.execute(text("SELECT experiment_id, user_id, role FROM experiment_members ORDER BY 1")).all()
        registered_by = conn.execute(text("SELECT registered_by FROM subjects WHERE id = 7")).scalar()
        scope = conn.execute(text("SELECT count(*) FROM api_tokens WHERE scope <> 'write'")).scalar()
    engine.dispose()
    assert [tuple(m) for m in members] == [(1, 1, "owner"), (2, 2, "owner")]
    assert registered_by == 2 and scope == 0


def _old_session(conn, sid: int, subject_id: int, operator: str, latin_row: int | None, status: str = "running"):
    schedule = json.dumps({"method": "latin_square", "latin_row": latin_row, "latin_rows": 3, "slots": []})
    _insert(
        conn,
        "INSERT INTO sessions (id, experiment_id, subject_id, subject_index, seed, schedule, schedule_sha256, status,"
        " current_slot, operator, created_by, created_at) VALUES (:id, 1, :subject, :idx, 1, :schedule, :sha, :status,"
        " 0, :operator, 'alice', :now)",
        id=sid,
        subject=subject_id,
        idx=sid - 1,
        schedule=schedule,
        sha=f"sha{sid}",
        status=status,
        operator=operator,
    )


def test_existing_sessions_keep_their_rows_and_answers_their_times(empty_database_url):
    """0004: a person session keeps the row its stored schedule ran (schedule and hash
    untouched), a virtual one holds none; an answer's tap time is its upload time; an
    attempt re-run while awaiting responses no longer reads as awaiting."""
    url = empty_database_url
    upgrade(url, "0003_sec")
    engine = create_engine(url)
    with engine.begin() as conn:
        _experiment(conn, 1, "A", "cli")
        for n in (1, 2, 3):
            _insert(
                conn,
                "INSERT INTO subjects (id, code, notes, created_at, updated_at) VALUES (:id, :code, '', :now, :now)",
                id=n,
                code=f"S0{n}",
            )
        _old_session(conn, 1, 1, "virtual", 0)
        _old_session(conn, 2, 2, "person", 1)
        _old_session(conn, 3, 3, "person", 2, status="abandoned")
        for tid, attempt, state, superseded in ((1, 1, "awaiting_responses", True), (2, 2, "complete", False)):
            _insert(
                conn,
                "INSERT INTO trials (id, session_id, slot, attempt, condition_key, condition, repetition, trial_seed,"
                " state, superseded, created_at) VALUES (:id, 2, 0, :attempt, 'k', '{}', 0, 1, :state, :sup, :now)",
                id=tid,
                attempt=attempt,
                state=state,
                sup=superseded,
            )
        _insert(
            conn,
            "INSERT INTO responses (id, session_id, trial_id, idempotency_key, payload_sha256, kind, actor, created_at)"
            " VALUES (1, 2, 2, 'k1', 'h', 'maneuverability', 'tablet', :now)",
        )
    upgrade(url)
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT id, allocation_row, pilot, schedule_sha256 FROM sessions ORDER BY id")).all()
        states = conn.execute(text("SELECT id, state FROM trials ORDER BY id")).all()
        answered = conn.execute(text("SELECT answered_at, created_at FROM responses")).one()
    engine.dispose()
    assert [(r[0], r[1], bool(r[2]), r[3]) for r in rows] == [
        (1, None, False, "sha1"),
        (2, 1, False, "sha2"),
        (3, 2, False, "sha3"),
    ]
    assert [tuple(s) for s in states] == [(1, "superseded"), (2, "complete")]
    assert answered[0] == answered[1]


def test_codes_that_differ_only_in_case_stop_the_upgrade(empty_database_url):
    """0007 makes codes unique ignoring case; existing s01 / S01 are named, and nothing changes."""
    url = empty_database_url
    upgrade(url, "0006_power")
    engine = create_engine(url)
    with engine.begin() as conn:
        for n, code in enumerate(("S01", "s01", "S02", "P7", "p7"), 1):
            _insert(
                conn,
                "INSERT INTO subjects (id, code, notes, created_at, updated_at) VALUES (:id, :code, '', :now, :now)",
                id=n,
                code=code,
            )
    with pytest.raises(RuntimeError, match=r"differ only in case: P7 = p7; S01 = s01\. Rename one"):
        upgrade(url)
    with engine.connect() as conn:
        revision = MigrationContext.configure(conn).get_current_revision()
    engine.dispose()
    assert revision == "0006_power"


def test_upgrades_keep_sessions_trials_and_answers(empty_database_url):
    """From the first schema with sessions to the newest: nothing that references a moved
    table is lost (SQLite moves a table to alter it; with foreign keys on, dropping the
    old subjects table failed and dropping sessions would delete their trials and answers)."""
    url = empty_database_url
    upgrade(url, "0002")
    engine = create_engine(url)
    with engine.begin() as conn:
        _experiment(conn, 1, "A", "cli")
        _insert(
            conn, "INSERT INTO subjects (id, code, notes, created_at, updated_at) VALUES (1, 'S01', '', :now, :now)"
        )
        _old_session(conn, 1, 1, "person", 0)
        _insert(
            conn,
            "INSERT INTO trials (id, session_id, slot, attempt, condition_key, condition, repetition, trial_seed,"
            " state, superseded, created_at) VALUES (1, 1, 0, 1, 'k', '{}', 0, 1, 'complete', :f, :now)",
            f=False,
        )
        _insert(
            conn,
            "INSERT INTO responses (id, session_id, trial_id, idempotency_key, payload_sha256, kind, actor, created_at)"
            " VALUES (1, 1, 1, 'k1', 'h', 'maneuverability', 'tablet', :now)",
        )
    upgrade(url)
    with engine.connect() as conn:
        counts = [conn.execute(text(f"SELECT count(*) FROM {t}")).scalar() for t in ("sessions", "trials", "responses")]
        row = conn.execute(text("SELECT allocation_row FROM sessions")).scalar()
    engine.dispose()
    assert counts == [1, 1, 1] and row == 0


def test_trials_stored_before_the_fidelity_check_have_no_record(empty_database_url):
    """0008 adds trials.fidelity; existing trials keep everything and get none (the CLI fills it in)."""
    url = empty_database_url
    upgrade(url, "0007_allocation")
    engine = create_engine(url)
    with engine.begin() as conn:
        _experiment(conn, 1, "A", "cli")
        _insert(
            conn, "INSERT INTO subjects (id, code, notes, created_at, updated_at) VALUES (1, 'S01', '', :now, :now)"
        )
        _old_session(conn, 1, 1, "person", 0)
        _insert(
            conn,
            "INSERT INTO trials (id, session_id, slot, attempt, condition_key, condition, repetition, trial_seed,"
            " state, superseded, created_at, peak_load_force) VALUES (1, 1, 0, 1, 'k', '{}', 0, 1, 'complete', :f,"
            " :now, 3.5)",
            f=False,
        )
    upgrade(url)
    with engine.connect() as conn:
        row = conn.execute(text("SELECT state, peak_load_force, fidelity FROM trials")).one()
    engine.dispose()
    assert tuple(row) == ("complete", 3.5, None)
