"""The audit_events table: one row per write, each with its own HMAC, linked into one keyed chain."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import String, Text
from sqlalchemy.orm import Mapped, mapped_column

from app.db import Base, JSONType, UTCDateTime


class AuditEvent(Base):
    __tablename__ = "audit_events"

    # The order of writing; gaps are rolled-back transactions.
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    actor: Mapped[str] = mapped_column(String(120))
    action: Mapped[str] = mapped_column(String(60))
    entity: Mapped[str] = mapped_column(String(60))
    entity_id: Mapped[str | None] = mapped_column(String(120))
    before: Mapped[Any | None] = mapped_column(JSONType)
    after: Mapped[Any | None] = mapped_column(JSONType)
    note: Mapped[str | None] = mapped_column(Text)
    # Random, so that two equal events in one microsecond get different MACs, and the
    # unique MAC refuses only a copied row.
    nonce: Mapped[str] = mapped_column(String(16))
    # HMAC of the event's content and nonce, computed by the writer (no lock needed).
    mac: Mapped[str] = mapped_column(String(64), unique=True)
    # The chain: position (1, 2, …), the previous link and this link, set when the event
    # is sealed (SQLite: by the writer; PostgreSQL: by the sealer, in commit order).
    seq: Mapped[int | None] = mapped_column(unique=True)
    prev_hash: Mapped[str | None] = mapped_column(String(64))
    hash: Mapped[str | None] = mapped_column(String(64), unique=True)
