"""A new session's schedule (seconds of CPU for thousands of trials with a run-length limit) is
built before the request's write transaction, never inside it."""

from __future__ import annotations

from app.sessions import service
from tests.sessions.helpers import small_protocol
from tests.support.writes import watching_writes


def test_the_schedule_is_built_outside_the_write_transaction(api, database, monkeypatch):
    e = api.post("/api/v1/experiments", json={"name": "sched", "protocol": small_protocol(repetitions=3)}).json()
    subject = api.post("/api/v1/subjects", json={"code": "SCH1", "consent": {"by": "test"}}).json()
    calls: list[int] = []
    real = service.build_schedule

    def watched(*args, **kwargs):
        calls.append(len(watch.open))
        return real(*args, **kwargs)

    monkeypatch.setattr(service, "build_schedule", watched)
    with watching_writes(database.engine) as watch:
        r = api.post(f"/api/v1/experiments/{e['id']}/sessions", json={"subject_id": subject["id"]})
    assert r.status_code == 201, r.text
    assert watch.begun >= 1
    assert calls == [0]  # built once, with no write transaction open
    # the schedule it stored is the one the protocol gives this subject and index
    again = real(service.Protocol.model_validate(small_protocol(repetitions=3)), r.json()["seed"], subject_index=0)
    assert r.json()["schedule_sha256"] == service.schedule_sha256(again)
