"""Write, seal and verify the audit chain.

Every event carries the HMAC of its own content (``mac``), computed by the writer with the
installation's audit key (``Settings.resolved_audit_key``, kept outside the database).
Sealing then links the events into one chain: event ``seq`` stores the previous link
(``prev_hash``) and its own link ``hash = HMAC(key, seq | prev_hash | mac)``. Editing an
event breaks its ``mac``; deleting, inserting or reordering breaks the links; cutting the
newest events is found against a checkpoint (`checkpoint`, `verify(against=…)`); none of
it can be recomputed without the key.

On SQLite the writer seals its own event: writers already take turns on the database's
write lock, so the chain costs no extra serialisation. On PostgreSQL writers run in
parallel and only append; `seal_pending` (one sealer at a time, `app.audit.sealer`) links
the committed events in order, off the requests' transactions. See
docs/decisions/0005-audit-chain-sealed-off-the-write-path.md.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import json
import logging
import secrets
from dataclasses import dataclass
from typing import Any

from sqlalchemy import bindparam, insert, select, text, update
from sqlalchemy.orm import Session

from app.audit.models import AuditEvent
from app.config import get_settings
from app.db import after_commit, utcnow

log = logging.getLogger("assistlab.audit")

GENESIS = "0" * 64
CHECKPOINT_PREFIX = "assistlab-audit-checkpoint-v1"
# PostgreSQL: one sealer at a time, across processes (requests never take this lock).
_PG_SEALER_LOCK = 0x417564  # "Aud"
_KEYS: dict[tuple[str | None, str], bytes] = {}
_sealed_listeners: list = []


def chain_key() -> bytes:
    """This installation's audit key (read once per configuration)."""
    settings = get_settings()
    configured = settings.audit_key.get_secret_value() if settings.audit_key is not None else None
    cache_key = (configured, str(settings.data_dir.resolve()))
    key = _KEYS.get(cache_key)
    if key is None:
        key = _KEYS[cache_key] = settings.resolved_audit_key()
    return key


def _json_default(value: Any) -> Any:
    if isinstance(value, dt.datetime):
        return value.astimezone(dt.UTC).isoformat()
    if isinstance(value, dt.date):
        return value.isoformat()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def jsonable(value: Any) -> Any:
    """Round-trip through JSON so what is authenticated is exactly what is stored."""
    if value is None:
        return None
    return json.loads(json.dumps(value, default=_json_default, sort_keys=True))


def canonical_content(event: Any) -> str:
    """The canonical JSON of an event's content (what its ``mac`` authenticates)."""
    payload = {
        "at": event.at.astimezone(dt.UTC).isoformat(timespec="microseconds"),
        "actor": event.actor,
        "action": event.action,
        "entity": event.entity,
        "entity_id": event.entity_id,
        "before": event.before,
        "after": event.after,
        "note": event.note,
        "nonce": event.nonce,
    }
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def _hmac(key: bytes, message: str) -> str:
    return hmac.new(key, message.encode(), hashlib.sha256).hexdigest()


def event_mac(key: bytes, event: Any) -> str:
    return _hmac(key, canonical_content(event))


def chain_link(key: bytes, seq: int, prev_hash: str, mac: str) -> str:
    return _hmac(key, f"{seq}|{prev_hash}|{mac}")


@dataclass
class _Event:
    at: dt.datetime
    actor: str
    action: str
    entity: str
    entity_id: str | None
    before: Any
    after: Any
    note: str | None
    nonce: str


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
) -> None:
    """Append one event inside the caller's transaction (sealed on SQLite, pending on PostgreSQL)."""
    db.flush()  # the caller's pending rows first, as before the chain's own row
    event = _Event(
        at=utcnow(),
        actor=actor,
        action=action,
        entity=entity,
        entity_id=None if entity_id is None else str(entity_id),
        before=jsonable(before),
        after=jsonable(after),
        note=note,
        nonce=secrets.token_hex(8),
    )
    key = chain_key()
    row = {**event.__dict__, "mac": event_mac(key, event)}
    if db.get_bind().dialect.name == "sqlite":
        # this transaction holds the database's write lock: the chain's end cannot move
        last = db.execute(_LAST_LINK).first()
        seq, prev = (last.seq + 1, last.hash) if last else (1, GENESIS)
        row.update(seq=seq, prev_hash=prev, hash=chain_link(key, seq, prev, row["mac"]))
    else:
        after_commit(db, _notify_pending)
    # a Core INSERT (no ORM flush machinery: it cost ~0.5 ms of every write request)
    db.execute(_INSERT, row)


_LAST_LINK = (
    select(AuditEvent.seq, AuditEvent.hash).where(AuditEvent.seq.is_not(None)).order_by(AuditEvent.seq.desc()).limit(1)
)
_INSERT = insert(AuditEvent.__table__)
_CONTENT = (
    AuditEvent.id,
    AuditEvent.at,
    AuditEvent.actor,
    AuditEvent.action,
    AuditEvent.entity,
    AuditEvent.entity_id,
    AuditEvent.before,
    AuditEvent.after,
    AuditEvent.note,
    AuditEvent.nonce,
    AuditEvent.mac,
)
_SEAL = (
    update(AuditEvent.__table__)
    .where(AuditEvent.__table__.c.id == bindparam("b_id"))
    .values(seq=bindparam("b_seq"), prev_hash=bindparam("b_prev"), hash=bindparam("b_hash"))
)


def on_pending(listener) -> None:
    """Call ``listener()`` whenever this process commits an event that awaits sealing."""
    _sealed_listeners.append(listener)


def remove_listener(listener) -> None:
    _sealed_listeners.remove(listener)


def _notify_pending() -> None:
    for listener in list(_sealed_listeners):
        listener()


def has_pending(db: Session) -> bool:
    """Whether some committed event awaits sealing (a cheap read)."""
    return db.execute(select(AuditEvent.id).where(AuditEvent.seq.is_(None)).limit(1)).first() is not None


def seal_pending(db: Session, *, limit: int = 5000, skip: set[int] | None = None) -> int:
    """Link up to ``limit`` committed, unsealed events into the chain, in the order written.

    Returns how many were sealed; 0 if another sealer holds the turn (PostgreSQL). An
    event whose content does not match its ``mac`` (written without the key) is left
    unsealed, logged once (its id is added to ``skip``), and named by `verify`.
    """
    if db.get_bind().dialect.name == "postgresql":
        if not db.scalar(text("SELECT pg_try_advisory_xact_lock(:k)"), {"k": _PG_SEALER_LOCK}):
            return 0
    key = chain_key()
    last = db.execute(_LAST_LINK).first()
    seq, prev = (last.seq, last.hash) if last else (0, GENESIS)
    query = select(*_CONTENT).where(AuditEvent.seq.is_(None)).order_by(AuditEvent.id).limit(limit)
    if skip:
        query = query.where(AuditEvent.id.not_in(skip))
    links = []
    for event in db.execute(query):
        if not hmac.compare_digest(event_mac(key, event), event.mac):
            log.error("audit event id %s does not match its MAC (written without the audit key); not sealed", event.id)
            if skip is not None:
                skip.add(event.id)
            continue
        seq += 1
        link = chain_link(key, seq, prev, event.mac)
        links.append({"b_id": event.id, "b_seq": seq, "b_prev": prev, "b_hash": link})
        prev = link
    if links:
        db.execute(_SEAL, links)
    return len(links)


# -- checkpoints ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Checkpoint:
    """A signed chain head: event ``seq`` had link ``hash`` when it was issued."""

    seq: int
    hash: str
    issued_at: str

    def token(self, key: bytes) -> str:
        body = f"{CHECKPOINT_PREFIX}:{self.seq}:{self.hash}:{self.issued_at}"
        return f"{body}:{_hmac(key, body)}"


class BadCheckpoint(ValueError):
    """A checkpoint that is malformed or not signed with this installation's key."""


def parse_checkpoint(token: str, key: bytes) -> Checkpoint:
    """Read a checkpoint printed by `assistlab audit checkpoint`; checks its signature."""
    parts = token.strip().split(":")
    if len(parts) != 5 or parts[0] != CHECKPOINT_PREFIX or not parts[1].isdigit():
        raise BadCheckpoint(f"not an audit checkpoint (expected '{CHECKPOINT_PREFIX}:<seq>:<hash>:<time>:<signature>')")
    body = ":".join(parts[:4])
    if not hmac.compare_digest(_hmac(key, body), parts[4]):
        raise BadCheckpoint("the checkpoint's signature does not match this installation's audit key")
    return Checkpoint(seq=int(parts[1]), hash=parts[2], issued_at=parts[3])


def checkpoint(db: Session) -> Checkpoint:
    """The current head of the sealed chain (seal what is pending first, in a write session)."""
    last = db.execute(_LAST_LINK).first()
    issued = utcnow().strftime("%Y%m%dT%H%M%SZ")
    return Checkpoint(seq=last.seq, hash=last.hash, issued_at=issued) if last else Checkpoint(0, GENESIS, issued)


# -- verification ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ChainReport:
    """Outcome of a verification: ``ok``, events checked, the first broken one, if any."""

    ok: bool
    checked: int
    broken_seq: int | None = None
    reason: str | None = None
    head: int = 0  # the last sealed event's seq
    pending: int = 0  # events written but not yet sealed (their own MAC checked)


def verify(db: Session, *, against: Checkpoint | None = None, batch: int = 2000) -> ChainReport:
    """Walk the chain in order and report the first event whose content or link is wrong.

    Events not yet sealed have their own MAC checked. ``against``: the chain must still
    hold the checkpoint's head unchanged (truncation and rewriting since then are found).
    """
    key = chain_key()
    prev_hash, expected_seq, checked = GENESIS, 1, 0
    at_checkpoint: str | None = None
    while True:
        rows = db.execute(
            select(*_CONTENT, AuditEvent.seq, AuditEvent.prev_hash, AuditEvent.hash)
            .where(AuditEvent.seq >= expected_seq)
            .order_by(AuditEvent.seq)
            .limit(batch)
        ).all()
        if not rows:
            break
        for event in rows:
            if event.seq != expected_seq:
                return ChainReport(
                    False, checked, event.seq, f"event {expected_seq} is missing (next event is {event.seq})"
                )
            if not hmac.compare_digest(event_mac(key, event), event.mac):
                return ChainReport(False, checked, event.seq, "content does not match its MAC (event edited)")
            if event.prev_hash != prev_hash or not hmac.compare_digest(
                chain_link(key, event.seq, prev_hash, event.mac), event.hash or ""
            ):
                return ChainReport(
                    False, checked, event.seq, "link does not follow the previous event (events removed or reordered)"
                )
            if against is not None and event.seq == against.seq:
                at_checkpoint = event.hash
            prev_hash = event.hash
            expected_seq += 1
            checked += 1
    head = expected_seq - 1
    pending = 0
    last_id = 0
    while True:
        rows = db.execute(
            select(*_CONTENT)
            .where(AuditEvent.seq.is_(None), AuditEvent.id > last_id)
            .order_by(AuditEvent.id)
            .limit(batch)
        ).all()
        if not rows:
            break
        for event in rows:
            if not hmac.compare_digest(event_mac(key, event), event.mac):
                return ChainReport(
                    False, checked, None, f"unsealed event id {event.id}: content does not match its MAC", head, pending
                )
            pending += 1
            checked += 1
            last_id = event.id
    if against is not None and against.seq > 0:
        if head < against.seq:
            return ChainReport(
                False,
                checked,
                head + 1,
                f"truncated: the chain ends at event {head}, the checkpoint of {against.issued_at} "
                f"saw event {against.seq}",
                head,
                pending,
            )
        if at_checkpoint != against.hash:
            return ChainReport(
                False,
                checked,
                against.seq,
                f"rewritten: event {against.seq} is not the one the checkpoint of {against.issued_at} saw",
                head,
                pending,
            )
    return ChainReport(True, checked, head=head, pending=pending)
