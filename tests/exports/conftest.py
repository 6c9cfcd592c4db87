"""Fixtures of the export tests: a fabricated study, and a second empty database for round trips."""

from __future__ import annotations

import os
import shutil

import pytest
from sqlalchemy import text

from tests.exports.helpers import fabricate_study


@pytest.fixture
def study(database):
    """3 subjects × 6 trials (2 mass sets × 3 boxes), with small signal blobs; the experiment id."""
    return fabricate_study(database, n_subjects=3, signals=True)


@pytest.fixture
def empty_database(_template, tmp_path):
    """Another fresh migrated database (the target of an import)."""
    from app.db import Database

    kind, base, name, admin = _template
    if kind == "sqlite":
        path = tmp_path / "empty.db"
        shutil.copyfile(base, path)
        db = Database(f"sqlite:///{path}")
        yield db
        db.dispose()
        return
    db_name = f"al_e_{os.getpid()}_{os.urandom(3).hex()}"
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{db_name}" TEMPLATE "{name}"'))
    db = Database(base.set(database=db_name).render_as_string(hide_password=False))
    yield db
    db.dispose()
    with admin.connect() as conn:
        conn.execute(text(f'DROP DATABASE IF EXISTS "{db_name}" WITH (FORCE)'))
