"""Run Alembic from code, wherever the package is installed."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.script import ScriptDirectory
from alembic.util import CommandError

from app.storage import ensure_private_database

MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"


def alembic_config(url: str) -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # Alembic's ini interpolation would read a "%" in a password as a placeholder.
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    """Bring the database at ``url`` to ``revision`` (default: the newest); a new SQLite file is created 0600."""
    ensure_private_database(url)
    command.upgrade(alembic_config(url), revision)


def known_revision(revision: str) -> bool:
    """Whether ``revision`` is one of this version's migrations (a backup it can restore)."""
    try:
        return ScriptDirectory.from_config(alembic_config("sqlite://")).get_revision(revision) is not None
    except CommandError:
        return False


def current_heads() -> tuple[str, ...]:

    return tuple(ScriptDirectory.from_config(alembic_config("sqlite://")).get_heads())
