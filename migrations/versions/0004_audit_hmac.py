"""audit chain keyed with HMAC; events sealed into it apart from their writing

Every existing event is re-linked in its order with the installation's audit key
(ASSISTLAB_AUDIT_KEY or DATA_DIR/audit_key). The unkeyed SHA-256 chain is checked first,
and the outcome is kept in the chain itself: one `audit.rekey` event after the migrated
ones says whether the old chain was whole, or where it was broken (a broken chain is
carried over as it was, never repaired, so that nothing is hidden by the migration).

Revision ID: 0004_audit
Revises: 0003_sec
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import json
import secrets
from types import SimpleNamespace

import sqlalchemy as sa
from alembic import op
from sqlalchemy import Text  # noqa: F401
from sqlalchemy.dialects import postgresql

import app.db
from app.config import get_settings

revision = "0004_audit"
down_revision = "0003_sec"
branch_labels = None
depends_on = None

GENESIS = "0" * 64
_JSON = sa.JSON().with_variant(postgresql.JSONB(astext_type=Text()), "postgresql")
_BATCH = 2000


def _content(row, *, with_chain: bool) -> str:
    payload = {
        "at": row.at.astimezone(dt.UTC).isoformat(timespec="microseconds"),
        "actor": row.actor,
        "action": row.action,
        "entity": row.entity,
        "entity_id": row.entity_id,
        "before": row.before,
        "after": row.after,
        "note": row.note,
    }
    if with_chain:  # the SHA-256 chain of 0001 hashed its own seq and prev_hash as well
        payload.update(seq=row.seq, prev_hash=row.prev_hash)
    else:
        payload["nonce"] = row.nonce
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def _mac(key: bytes, message: str) -> str:
    return hmac.new(key, message.encode(), hashlib.sha256).hexdigest()


def _old_table(name: str) -> sa.Table:
    return sa.Table(
        name,
        sa.MetaData(),
        sa.Column("seq", sa.Integer, primary_key=True),
        sa.Column("at", app.db.UTCDateTime()),
        sa.Column("actor", sa.String(120)),
        sa.Column("action", sa.String(60)),
        sa.Column("entity", sa.String(60)),
        sa.Column("entity_id", sa.String(120)),
        sa.Column("before", _JSON),
        sa.Column("after", _JSON),
        sa.Column("prev_hash", sa.String(64)),
        sa.Column("hash", sa.String(64)),
        sa.Column("note", sa.Text),
    )


def upgrade() -> None:
    bind = op.get_bind()
    is_pg = bind.dialect.name == "postgresql"
    if is_pg:  # constraint (index) names are global in PostgreSQL: free them for the new table
        op.execute("ALTER TABLE audit_events RENAME CONSTRAINT pk_audit_events TO pk_audit_events_sha256")
        op.execute("ALTER TABLE audit_events RENAME CONSTRAINT uq_audit_events_hash TO uq_audit_events_sha256_hash")
    op.rename_table("audit_events", "audit_events_sha256")
    new = op.create_table(
        "audit_events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("at", app.db.UTCDateTime(timezone=True), nullable=False),
        sa.Column("actor", sa.String(length=120), nullable=False),
        sa.Column("action", sa.String(length=60), nullable=False),
        sa.Column("entity", sa.String(length=60), nullable=False),
        sa.Column("entity_id", sa.String(length=120), nullable=True),
        sa.Column("before", _JSON, nullable=True),
        sa.Column("after", _JSON, nullable=True),
        sa.Column("note", sa.Text(), nullable=True),
        sa.Column("nonce", sa.String(length=16), nullable=False),
        sa.Column("mac", sa.String(length=64), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=True),
        sa.Column("prev_hash", sa.String(length=64), nullable=True),
        sa.Column("hash", sa.String(length=64), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_events")),
        sa.UniqueConstraint("hash", name=op.f("uq_audit_events_hash")),
        sa.UniqueConstraint("mac", name=op.f("uq_audit_events_mac")),
        sa.UniqueConstraint("seq", name=op.f("uq_audit_events_seq")),
    )
    old = _old_table("audit_events_sha256")
    count = bind.execute(sa.select(sa.func.count()).select_from(old)).scalar()
    if count:
        key = get_settings().resolved_audit_key()
        seq, prev_old, prev_new, broken, last_at = 0, GENESIS, GENESIS, None, None
        while True:
            rows = bind.execute(sa.select(old).where(old.c.seq > seq).order_by(old.c.seq).limit(_BATCH)).all()
            if not rows:
                break
            batch = []
            for row in rows:
                if broken is None:
                    if row.seq != seq + 1:
                        broken = f"event {seq + 1} was missing (next was {row.seq})"
                    elif row.prev_hash != prev_old:
                        broken = f"event {row.seq}'s prev_hash did not match the previous event"
                    elif hashlib.sha256(_content(row, with_chain=True).encode()).hexdigest() != row.hash:
                        broken = f"event {row.seq}'s content did not match its hash (edited)"
                seq, prev_old = row.seq, row.hash
                nonce = secrets.token_hex(8)
                mac = _mac(key, _content(SimpleNamespace(**row._asdict(), nonce=nonce), with_chain=False))
                link = _mac(key, f"{row.seq}|{prev_new}|{mac}")
                batch.append({c: getattr(row, c) for c in ("at", "actor", "action", "entity", "entity_id", "note")})
                batch[-1].update(
                    id=row.seq,
                    before=row.before,
                    after=row.after,
                    nonce=nonce,
                    mac=mac,
                    seq=row.seq,
                    prev_hash=prev_new,
                    hash=link,
                )
                prev_new, last_at = link, row.at
            bind.execute(new.insert(), batch)
        note = f"{count} events re-linked with the audit key; the SHA-256 chain was " + (
            f"BROKEN: {broken}" if broken else "whole"
        )
        event = {
            "at": max(dt.datetime.now(dt.UTC), last_at),
            "actor": "system",
            "action": "audit.rekey",
            "entity": "audit_chain",
            "entity_id": None,
            "before": None,
            "after": {"events": count, "sha256_chain": broken or "whole"},
            "note": note,
            "nonce": secrets.token_hex(8),
        }
        mac = _mac(key, _content(SimpleNamespace(**event), with_chain=False))
        seq += 1
        bind.execute(
            new.insert(),
            [
                {
                    **event,
                    "id": seq,
                    "mac": mac,
                    "seq": seq,
                    "prev_hash": prev_new,
                    "hash": _mac(key, f"{seq}|{prev_new}|{mac}"),
                }
            ],
        )
    op.drop_table("audit_events_sha256")
    if is_pg:
        op.execute(
            "SELECT setval(pg_get_serial_sequence('audit_events', 'id'), COALESCE(MAX(id), 0) + 1, false) FROM audit_events"
        )


def downgrade() -> None:
    """Back to the unkeyed SHA-256 chain of 0001, re-linked over the sealed events in order."""
    bind = op.get_bind()
    if bind.dialect.name == "postgresql":
        op.execute("ALTER TABLE audit_events RENAME CONSTRAINT pk_audit_events TO pk_audit_events_hmac")
        op.execute("ALTER TABLE audit_events RENAME CONSTRAINT uq_audit_events_hash TO uq_audit_events_hmac_hash")
    op.rename_table("audit_events", "audit_events_hmac")
    op.create_table(
        "audit_events",
        sa.Column("seq", sa.Integer(), autoincrement=False, nullable=False),
        sa.Column("at", app.db.UTCDateTime(timezone=True), nullable=False),
        sa.Column("actor", sa.String(length=120), nullable=False),
        sa.Column("action", sa.String(length=60), nullable=False),
        sa.Column("entity", sa.String(length=60), nullable=False),
        sa.Column("entity_id", sa.String(length=120), nullable=True),
        sa.Column("before", _JSON, nullable=True),
        sa.Column("after", _JSON, nullable=True),
        sa.Column("prev_hash", sa.String(length=64), nullable=False),
        sa.Column("hash", sa.String(length=64), nullable=False),
        sa.Column("note", sa.Text(), nullable=True),
        sa.PrimaryKeyConstraint("seq", name=op.f("pk_audit_events")),
        sa.UniqueConstraint("hash", name=op.f("uq_audit_events_hash")),
    )
    hmac_table = sa.Table(
        "audit_events_hmac",
        sa.MetaData(),
        sa.Column("id", sa.Integer, primary_key=True),
        *[c.copy() for c in _old_table("x").columns if c.name not in ("seq", "prev_hash", "hash")],
        sa.Column("seq", sa.Integer),
    )
    old = _old_table("audit_events")
    # sealed events in chain order, then any still pending in the order written
    rows = bind.execute(
        sa.select(hmac_table).order_by(hmac_table.c.seq.is_(None), hmac_table.c.seq, hmac_table.c.id)
    ).all()
    prev, batch = GENESIS, []
    for seq, row in enumerate(rows, start=1):
        values = {
            c: getattr(row, c) for c in ("at", "actor", "action", "entity", "entity_id", "before", "after", "note")
        }
        values.update(seq=seq, prev_hash=prev)
        values["hash"] = prev = hashlib.sha256(
            _content(SimpleNamespace(**values), with_chain=True).encode()
        ).hexdigest()
        batch.append(values)
    if batch:
        bind.execute(old.insert(), batch)
    op.drop_table("audit_events_hmac")
