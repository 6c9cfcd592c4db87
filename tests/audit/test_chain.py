"""The audit chain: every write leaves an event; tampering is found and named, also by
someone who can write the database and recompute hashes, but does not hold the key."""

from __future__ import annotations

import hashlib
import hmac
import threading
import time

import pytest
from sqlalchemy import select, text

from app.audit.models import AuditEvent
from app.audit.service import (
    BadCheckpoint,
    Checkpoint,
    canonical_content,
    chain_key,
    checkpoint,
    parse_checkpoint,
    seal_pending,
)
from app.audit.service import verify as verify_chain
from tests.audit.helpers import chain, seal_all


def verify(database, **kw):
    with database.unit_of_work(write=False) as db:
        return verify_chain(db, **kw)


def _subjects(api, *codes):
    for code in codes:
        assert api.post("/api/v1/subjects", json={"code": code}).status_code == 201


def test_writes_are_audited_and_chain_verifies(api, database):
    e = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).json()
    api.patch(f"/api/v1/experiments/{e['id']}", json={"description": "x"})
    api.post("/api/v1/subjects", json={"code": "S1"})
    events = chain(database)
    actions = [a for _s, a, _actor in events]
    assert {"experiment.create", "experiment.update", "subject.create", "user.create"} <= set(actions)
    assert [s for s, _a, _actor in events] == list(range(1, len(actions) + 1))
    report = verify(database)
    assert report.ok and report.checked == len(actions) and report.head == len(actions)


def test_failed_request_leaves_no_event(api, database):
    before = len(chain(database))
    assert api.post("/api/v1/experiments", json={"name": "A", "preset": "nope"}).status_code == 422
    assert len(chain(database)) == before


def test_edited_event_is_found(api, database):
    _subjects(api, "S1", "S2", "S3")
    seqs = [s for s, a, _ in chain(database) if a == "subject.create"]
    with database.engine.begin() as conn:
        conn.execute(text("UPDATE audit_events SET actor = 'mallory' WHERE seq = :s"), {"s": seqs[1]})
    report = verify(database)
    assert not report.ok and report.broken_seq == seqs[1] and "edited" in report.reason


def test_deleted_event_is_found(api, database):
    _subjects(api, "S1", "S2", "S3")
    seqs = [s for s, a, _ in chain(database) if a == "subject.create"]
    with database.engine.begin() as conn:
        conn.execute(text("DELETE FROM audit_events WHERE seq = :s"), {"s": seqs[1]})
    report = verify(database)
    assert not report.ok and report.broken_seq == seqs[2] and "missing" in report.reason


def test_reordered_events_are_found(api, database):
    _subjects(api, "S1", "S2", "S3")
    a, b = [s for s, act, _ in chain(database) if act == "subject.create"][:2]
    with database.engine.begin() as conn:  # swap the two events' places in the chain
        conn.execute(text("UPDATE audit_events SET seq = -1 WHERE seq = :a"), {"a": a})
        conn.execute(text("UPDATE audit_events SET seq = :a WHERE seq = :b"), {"a": a, "b": b})
        conn.execute(text("UPDATE audit_events SET seq = :b WHERE seq = -1"), {"b": b})
    report = verify(database)
    assert not report.ok and report.broken_seq == a and "reordered" in report.reason


def test_rewriting_with_recomputed_hashes_is_found(api, database):
    """Someone who can write the database edits an event and recomputes every hash from
    there on, the way the unkeyed chain allowed; without the key the chain still breaks."""
    _subjects(api, "S1", "S2", "S3")
    target = [s for s, a, _ in chain(database) if a == "subject.create"][1]
    guessed_key = b"not-the-installation-key"
    with database.unit_of_work(write=True) as db:
        events = db.scalars(select(AuditEvent).where(AuditEvent.seq >= target).order_by(AuditEvent.seq)).all()
        prev = events[0].prev_hash
        for event in events:
            if event.seq == target:
                event.actor = "mallory"
            event.mac = hmac.new(guessed_key, canonical_content(event).encode(), hashlib.sha256).hexdigest()
            event.prev_hash = prev
            event.hash = prev = hashlib.sha256(f"{event.seq}|{prev}|{event.mac}".encode()).hexdigest()
    report = verify(database)
    assert not report.ok and report.broken_seq == target and "edited" in report.reason


def test_truncation_is_found_against_a_checkpoint(api, database):
    _subjects(api, "S1", "S2")
    seal_all(database)
    with database.unit_of_work(write=False) as db:
        head = checkpoint(db)
    token = head.token(chain_key())
    _subjects(api, "S3")
    assert verify(database, against=parse_checkpoint(token, chain_key())).ok  # growth after it is fine
    seal_all(database)
    with database.engine.begin() as conn:  # cut the newest events, the checkpoint's head among them
        conn.execute(text("DELETE FROM audit_events WHERE seq >= :s"), {"s": head.seq - 1})
    assert verify(database).ok, "without a checkpoint a cut chain looks whole: that is what checkpoints are for"
    report = verify(database, against=parse_checkpoint(token, chain_key()))
    assert not report.ok and "truncated" in report.reason and f"saw event {head.seq}" in report.reason


def test_a_rewritten_head_is_found_against_a_checkpoint(api, database):
    """The checkpoint's head replaced by another sealed event at the same place (e.g. a
    chain rebuilt with the key from an older backup) is named as rewritten."""
    _subjects(api, "S1")
    seal_all(database)
    with database.unit_of_work(write=False) as db:
        head = checkpoint(db)
    forged = Checkpoint(seq=head.seq, hash="f" * 64, issued_at=head.issued_at)
    report = verify(database, against=parse_checkpoint(forged.token(chain_key()), chain_key()))
    assert not report.ok and "rewritten" in report.reason and report.broken_seq == head.seq


def test_a_checkpoint_not_signed_with_the_key_is_refused(api, database):
    seal_all(database)
    with database.unit_of_work(write=False) as db:
        head = checkpoint(db)
    with pytest.raises(BadCheckpoint, match="signature"):
        parse_checkpoint(head.token(b"another installation's key"), chain_key())
    with pytest.raises(BadCheckpoint, match="not an audit checkpoint"):
        parse_checkpoint("hello", chain_key())


def test_events_written_without_the_key_are_named_before_sealing(api, database):
    """An event inserted directly into the table (no key, so no valid MAC) is never
    sealed into the chain and makes verification fail."""
    seal_all(database)
    with database.engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO audit_events (at, actor, action, entity, nonce, mac) "
                "VALUES (:at, 'mallory', 'subject.delete', 'subject', '00', :mac)"
            ),
            {"at": "2026-01-01 00:00:00.000000+00:00", "mac": "0" * 64},
        )
    with database.unit_of_work(write=True) as db:
        assert seal_pending(db, skip=set()) == 0
    report = verify(database)
    assert not report.ok and "unsealed event" in report.reason and "does not match its MAC" in report.reason


def test_concurrent_writers_give_one_dense_chain(database, api):
    """Writers in parallel (PostgreSQL: no chain lock on the request path) still give a
    chain without gaps or doubles, in which every event verifies."""
    errors: list[str] = []

    def register(prefix):
        for i in range(10):
            r = api.post("/api/v1/subjects", json={"code": f"{prefix}{i}"})
            if r.status_code != 201:
                errors.append(f"{r.status_code} {r.text}")

    threads = [threading.Thread(target=register, args=(p,)) for p in "ABCD"]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    events = chain(database)
    assert [s for s, _a, _actor in events] == list(range(1, len(events) + 1))
    assert sum(a == "subject.create" for _s, a, _ in events) == 40
    assert verify(database).ok


def test_the_server_seals_what_it_writes(api, database):
    """No sealing by hand: the served app's sealer links new events within moments."""
    _subjects(api, "S1")
    deadline = time.monotonic() + 10
    while True:
        report = verify(database)
        if report.pending == 0 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert report.ok and report.pending == 0 and report.head == report.checked
