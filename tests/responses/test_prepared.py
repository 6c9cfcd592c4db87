"""An answer checked ahead of the write turn (`prepare_answer`) is stored by that check only
while the trial's standing answers are the ones it was checked against."""

from __future__ import annotations

import os
import sqlite3

import pytest
from sqlalchemy.engine import make_url

from app.errors import Invalid
from app.responses import service as responses
from tests.sessions.helpers import current, make_session, run, small_protocol

RATINGS = small_protocol(instruments={"maneuverability": True, "performance": {"criteria": ["motion", "safety"]}})
MOTION = {"kind": "performance", "criterion": "motion", "value": 3}
# The check is made ahead on SQLite only (PostgreSQL makes it in the write transaction).
pytestmark = pytest.mark.skipif(bool(os.environ.get("ASSISTLAB_TEST_DATABASE_URL")), reason="SQLite's writers' turn")


def _open_trial(api):
    s = make_session(api, protocol=RATINGS)
    _, t = current(api, s["id"])
    run(api, t["id"])
    return t["id"]


def test_a_check_made_stale_by_another_answer_is_made_again(api, database):
    trial_id = _open_trial(api)
    with database.unit_of_work(write=False) as db:
        prepared = responses.prepare_answer(db, trial_id, MOTION)
    assert prepared is not None and prepared.standing == () and not prepared.completes
    # meanwhile the same prompt is answered by another request
    r = api.post(f"/api/v1/trials/{trial_id}/responses", json=MOTION, headers={"Idempotency-Key": "first"})
    assert r.status_code == 201
    with pytest.raises(Invalid) as err, database.unit_of_work() as db:
        responses.submit_answer(db, trial_id, MOTION, key="second", actor="test", prepared=prepared)
    assert err.value.field == "criterion"
    answers = api.get(f"/api/v1/trials/{trial_id}").json()["responses"]
    assert [a["criterion"] for a in answers] == ["motion"]


def test_a_check_made_stale_by_an_undo_is_made_again(api, database):
    """The last answer undone after the check: the trial's completion is decided again."""
    trial_id = _open_trial(api)
    url = f"/api/v1/trials/{trial_id}/responses"
    for i, body in enumerate([{"kind": "maneuverability", "value": 1}, {**MOTION, "criterion": "safety"}]):
        assert api.post(url, json=body, headers={"Idempotency-Key": f"k{i}"}).status_code == 201
    with database.unit_of_work(write=False) as db:
        prepared = responses.prepare_answer(db, trial_id, MOTION)
    assert prepared is not None and prepared.completes  # the last prompt: it would complete the trial
    with database.unit_of_work() as db:
        responses.retract_last_answer(db, trial_id, "test", key="k1")
    with database.unit_of_work() as db:
        responses.submit_answer(db, trial_id, MOTION, key="k2", actor="test", prepared=prepared)
    trial = api.get(f"/api/v1/trials/{trial_id}").json()
    assert trial["state"] == "awaiting_responses"  # safety was undone: not complete
    assert sorted(a["criterion"] or a["kind"] for a in trial["responses"]) == ["maneuverability", "motion"]


def test_a_fresh_check_completes_the_trial(api, database):
    trial_id = _open_trial(api)
    url = f"/api/v1/trials/{trial_id}/responses"
    assert (
        api.post(url, json={"kind": "maneuverability", "value": 0}, headers={"Idempotency-Key": "m"}).status_code == 201
    )
    assert api.post(url, json=MOTION, headers={"Idempotency-Key": "mo"}).status_code == 201
    r = api.post(url, json={**MOTION, "criterion": "safety"}, headers={"Idempotency-Key": "sa"})
    assert r.status_code == 201
    assert api.get(f"/api/v1/trials/{trial_id}").json()["state"] == "complete"


def test_the_prompt_rules_are_checked_while_other_writers_may_write(api, database, monkeypatch):
    """An answer's check against the trial's rules runs before its write turn: meanwhile
    another connection can take SQLite's write lock at once."""
    trial_id = _open_trial(api)
    path = make_url(database.url).database
    writable: list[bool] = []
    real = responses.validate_answer

    def watched(*args, **kwargs):
        other = sqlite3.connect(path, timeout=0, isolation_level=None)
        try:
            other.execute("BEGIN IMMEDIATE")
            other.execute("ROLLBACK")
            writable.append(True)
        except sqlite3.OperationalError:
            writable.append(False)
        finally:
            other.close()
        return real(*args, **kwargs)

    monkeypatch.setattr(responses, "validate_answer", watched)
    r = api.post(f"/api/v1/trials/{trial_id}/responses", json=MOTION, headers={"Idempotency-Key": "k"})
    assert r.status_code == 201, r.text
    assert writable == [True]  # checked once, outside the turn
