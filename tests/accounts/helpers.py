"""Shared assertions for the accounts tests."""

from __future__ import annotations

from sqlalchemy import MetaData, create_engine, select


def database_dump(database_url: str) -> str:
    """Every row of every table as text, on either backend."""
    engine = create_engine(database_url)
    try:
        metadata = MetaData()
        metadata.reflect(engine)
        lines = []
        with engine.connect() as conn:
            for table in metadata.sorted_tables:
                for row in conn.execute(select(table)):
                    lines.append(f"{table.name}: {tuple(row)!r}")
        return "\n".join(lines)
    finally:
        engine.dispose()
