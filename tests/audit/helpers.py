"""Seal what is pending (PostgreSQL seals off the request path) and read the chain back."""

from __future__ import annotations

from sqlalchemy import select

from app.audit.models import AuditEvent
from app.audit.service import has_pending, seal_pending


def seal_all(database) -> None:
    for _ in range(100):
        with database.unit_of_work(write=True) as db:
            seal_pending(db)
        with database.unit_of_work(write=False) as db:
            if not has_pending(db):
                return
    raise AssertionError("events still pending after 100 sealing turns")


def chain(database):
    """(seq, action, actor) of every event, in chain order, after sealing."""
    seal_all(database)
    with database.unit_of_work(write=False) as db:
        return [(e.seq, e.action, e.actor) for e in db.scalars(select(AuditEvent).order_by(AuditEvent.seq))]
