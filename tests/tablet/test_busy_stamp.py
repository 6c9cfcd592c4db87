"""A tablet's poll is answered while the database takes no writes: its due last-seen stamp is
skipped (the next poll writes it), never a 503 for a read."""

from __future__ import annotations

import datetime as dt

import pytest
from sqlalchemy import update

from app.db import utcnow, writer_gate
from app.tablet.models import TabletDevice
from tests.tablet.helpers import paired_tablet, started_session


def test_a_poll_whose_stamp_finds_the_database_busy_is_answered(app, api, database):
    gate = writer_gate(database.engine)
    if gate is None:
        pytest.skip("SQLite's one writers' turn: PostgreSQL writes a stamp beside other writers")
    s, _t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    with database.unit_of_work() as db:
        db.execute(update(TabletDevice).values(last_seen_at=utcnow() - dt.timedelta(minutes=1)))
    gate.timeout_s = 0.2
    gate.acquire()  # another writer holds the turn
    try:
        r = tablet.client.get("/tablet/api/state")
    finally:
        gate.release()
    assert r.status_code == 200, r.text
    assert r.json()["screen"] == "prompts"
    tablet.state()  # the next poll writes the stamp
    with database.unit_of_work(write=False) as db:
        seen = db.query(TabletDevice).one().last_seen_at
    assert utcnow() - seen < dt.timedelta(seconds=30)
