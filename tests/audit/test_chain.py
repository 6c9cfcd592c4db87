"""The audit chain: every write leaves an event; tampering is found and named."""

from __future__ import annotations

from sqlalchemy import select, text

from app.audit.models import AuditEvent
from app.audit.service import verify


def _events(database):
    with database.unit_of_work(write=False) as db:
        return [(e.seq, e.action, e.actor) for e in db.scalars(select(AuditEvent).order_by(AuditEvent.seq))]


def test_writes_are_audited_and_chain_verifies(api, database):
    e = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).json()
    api.patch(f"/api/v1/experiments/{e['id']}", json={"description": "x"})
    api.post("/api/v1/subjects", json={"code": "S1"})
    actions = [a for _s, a, _actor in _events(database)]
    assert {"experiment.create", "experiment.update", "subject.create", "user.create"} <= set(actions)
    assert [s for s, _a, _actor in _events(database)] == list(range(1, len(actions) + 1))
    with database.unit_of_work(write=False) as db:
        report = verify(db)
    assert report.ok and report.checked == len(actions)


def test_failed_request_leaves_no_event(api, database):
    before = len(_events(database))
    assert api.post("/api/v1/experiments", json={"name": "A", "preset": "nope"}).status_code == 422
    assert len(_events(database)) == before


def test_tampered_row_is_found(api, database):
    api.post("/api/v1/subjects", json={"code": "S1"})
    api.post("/api/v1/subjects", json={"code": "S2"})
    api.post("/api/v1/subjects", json={"code": "S3"})
    seqs = [s for s, a, _ in _events(database) if a == "subject.create"]
    with database.engine.begin() as conn:
        conn.execute(text("UPDATE audit_events SET actor = 'mallory' WHERE seq = :s"), {"s": seqs[1]})
    with database.unit_of_work(write=False) as db:
        report = verify(db)
    assert not report.ok and report.broken_seq == seqs[1] and "edited" in report.reason


def test_deleted_row_is_found(api, database):
    for code in ("S1", "S2", "S3"):
        api.post("/api/v1/subjects", json={"code": code})
    seqs = [s for s, a, _ in _events(database) if a == "subject.create"]
    with database.engine.begin() as conn:
        conn.execute(text("DELETE FROM audit_events WHERE seq = :s"), {"s": seqs[1]})
    with database.unit_of_work(write=False) as db:
        report = verify(db)
    assert not report.ok and report.broken_seq == seqs[2] and "missing" in report.reason
