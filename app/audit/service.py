"""Write and verify the audit chain.

Each row stores the SHA-256 of the previous row and the SHA-256 of its own canonical
content (which includes the previous hash), so editing, deleting or reordering any row
breaks the chain from that row on.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import insert, select, text
from sqlalchemy.orm import Session

from app.audit.models import AuditEvent
from app.db import utcnow

GENESIS = "0" * 64
# PostgreSQL: appends are serialised by a transaction-scoped advisory lock (SQLite writers
# already hold the database lock from BEGIN IMMEDIATE).
_PG_AUDIT_LOCK = 0x417564  # "Aud"


def _json_default(value: Any) -> Any:
    if isinstance(value, dt.datetime):
        return value.astimezone(dt.UTC).isoformat()
    if isinstance(value, dt.date):
        return value.isoformat()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def jsonable(value: Any) -> Any:
    """Round-trip through JSON so what is hashed is exactly what is stored."""
    if value is None:
        return None
    return json.loads(json.dumps(value, default=_json_default, sort_keys=True))


def canonical_content(event: AuditEvent) -> str:
    """The canonical JSON of a row's content (everything but its own hash)."""
    at = event.at.astimezone(dt.UTC).isoformat(timespec="microseconds")
    payload = {
        "seq": event.seq,
        "at": at,
        "actor": event.actor,
        "action": event.action,
        "entity": event.entity,
        "entity_id": event.entity_id,
        "before": event.before,
        "after": event.after,
        "prev_hash": event.prev_hash,
        "note": event.note,
    }
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def content_hash(event: AuditEvent) -> str:
    return hashlib.sha256(canonical_content(event).encode()).hexdigest()


def record(
    db: Session,
    *,
    actor: str,
    action: str,
    entity: str,
    entity_id: Any = None,
    before: Any = None,
    after: Any = None,
    note: str | None = None,
) -> AuditEvent:
    """Append one event to the chain inside the caller's transaction."""
    db.flush()  # the caller's pending rows first, as before the chain's own row
    if db.get_bind().dialect.name == "postgresql":
        db.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_AUDIT_LOCK})
    last = db.execute(_LAST_LINK).first()
    event = AuditEvent(
        seq=(last.seq + 1) if last else 1,
        at=utcnow(),
        actor=actor,
        action=action,
        entity=entity,
        entity_id=None if entity_id is None else str(entity_id),
        before=jsonable(before),
        after=jsonable(after),
        prev_hash=last.hash if last else GENESIS,
        note=note,
    )
    event.hash = content_hash(event)
    # a Core INSERT of the row (the event stays a plain object, outside the session): the
    # ORM's flush machinery cost ~0.5 ms of every write request
    db.execute(_INSERT, {c: getattr(event, c) for c in _COLUMNS})
    return event


_LAST_LINK = select(AuditEvent.seq, AuditEvent.hash).order_by(AuditEvent.seq.desc()).limit(1)
_INSERT = insert(AuditEvent.__table__)
_COLUMNS = tuple(c.key for c in AuditEvent.__table__.columns)


@dataclass(frozen=True)
class ChainReport:
    """Outcome of a verification: ``ok``, rows checked and the first broken row, if any."""

    ok: bool
    checked: int
    broken_seq: int | None = None
    reason: str | None = None


def verify(db: Session, *, batch: int = 2000) -> ChainReport:
    """Walk the chain in order and report the first row whose link or content is wrong."""
    prev_hash = GENESIS
    expected_seq = 1
    checked = 0
    last_seq = 0
    while True:
        rows = db.scalars(
            select(AuditEvent).where(AuditEvent.seq > last_seq).order_by(AuditEvent.seq).limit(batch)
        ).all()
        if not rows:
            return ChainReport(ok=True, checked=checked)
        for event in rows:
            if event.seq != expected_seq:
                return ChainReport(
                    False, checked, event.seq, f"row {expected_seq} is missing (next row is {event.seq})"
                )
            if event.prev_hash != prev_hash:
                return ChainReport(False, checked, event.seq, "prev_hash does not match the previous row's hash")
            if content_hash(event) != event.hash:
                return ChainReport(False, checked, event.seq, "content does not match its hash (row edited)")
            prev_hash = event.hash
            expected_seq += 1
            checked += 1
            last_seq = event.seq
        db.expunge_all()
