"""Shared assertions for the accounts tests."""

from __future__ import annotations

import sqlite3

from sqlalchemy.engine import make_url


def database_dump(database_url: str) -> str:
    """Every row of every table, as SQL text (includes what is still in the WAL)."""
    connection = sqlite3.connect(make_url(database_url).database)
    try:
        return "\n".join(connection.iterdump())
    finally:
        connection.close()
