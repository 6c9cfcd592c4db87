"""The import staging table: one row per import under way (docs/exports.md, "Import")."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import ForeignKey, Integer, String
from sqlalchemy.orm import Mapped, mapped_column

from app.db import Base, JSONType, UTCDateTime, utcnow


class ImportStaging(Base):
    """An import that has not been published yet.

    Its sessions, trials and answers are written batch by batch under ``holding_experiment_id``
    (an experiment in status ``importing`` that nobody lists); publishing moves those sessions
    to the target experiment in one short transaction and deletes this row. A row left by an
    import that died is discarded with everything it staged (``app.exports.importer``).
    """

    __tablename__ = "import_staging"

    id: Mapped[int] = mapped_column(primary_key=True)
    holding_experiment_id: Mapped[int] = mapped_column(ForeignKey("experiments.id", ondelete="CASCADE"), unique=True)
    target: Mapped[str] = mapped_column(String(200))
    source: Mapped[str] = mapped_column(String(500))
    file_sha256: Mapped[str] = mapped_column(String(64))
    actor: Mapped[str] = mapped_column(String(120))
    # Subjects this import registered: discarded with it unless a session elsewhere uses them.
    created_subject_ids: Mapped[list[Any]] = mapped_column(JSONType, default=list)
    host: Mapped[str] = mapped_column(String(255))
    pid: Mapped[int] = mapped_column(Integer)
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
    # Refreshed by every batch: a row not refreshed for a while belongs to a dead import.
    heartbeat_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utcnow)
