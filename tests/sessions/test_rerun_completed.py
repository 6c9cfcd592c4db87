"""Re-running a completed trial (a mis-tap on its last answer), and what a superseded attempt shows."""

from __future__ import annotations

import csv
import io
import zipfile

from tests.sessions.helpers import answer_all, current, make_session, run


def test_a_completed_trial_is_re_run_with_a_reason_and_its_answers_stay_superseded(api):
    s = make_session(api)
    _, first = current(api, s["id"])
    run(api, first["id"])
    answer_all(api, first["id"])
    after, nxt = current(api, s["id"])
    assert after["slots_complete"] == 1 and nxt["slot"] == 1

    r = api.post(f"/api/v1/trials/{first['id']}/rerun", json={})
    assert r.status_code == 422 and "reason" in r.json()["detail"]
    r = api.post(f"/api/v1/trials/{first['id']}/rerun", json={"reason": "mis-tap on the last answer"})
    assert r.status_code == 201, r.text
    new = r.json()
    assert (new["slot"], new["attempt"], new["state"]) == (0, 2, "pending")

    session = api.get(f"/api/v1/sessions/{s['id']}").json()
    assert session["current_slot"] == 0 and session["slots_complete"] == 0
    old = api.get(f"/api/v1/trials/{first['id']}").json()
    assert old["superseded"] is True and old["state"] == "complete"
    assert len(old["responses"]) >= 2  # kept in the record
    # out of the analysis: no observation of trial 1 is left until its new attempt completes
    long = api.get(f"/api/v1/experiments/{s['experiment_id']}/export", params={"format": "long"}).text
    assert {(row["trial"], row["attempt"]) for row in csv.DictReader(io.StringIO(long))} == set()


def test_only_the_latest_completed_trial_before_the_next_run(api):
    s = make_session(api)
    _, first = current(api, s["id"])
    run(api, first["id"])
    answer_all(api, first["id"])
    _, second = current(api, s["id"])
    run(api, second["id"])  # the next trial has run: trial 1 can no longer be re-run
    r = api.post(f"/api/v1/trials/{first['id']}/rerun", json={"reason": "late"})
    assert r.status_code == 409 and "latest completed trial" in r.json()["detail"]


def test_re_running_the_last_trial_reopens_a_complete_session(api):
    s = make_session(api)
    for _ in range(2):
        _, t = current(api, s["id"])
        run(api, t["id"])
        answer_all(api, t["id"])
    done = api.get(f"/api/v1/sessions/{s['id']}").json()
    assert done["status"] == "complete"
    last = [t for t in done["trials"] if t["slot"] == 1][-1]
    r = api.post(f"/api/v1/trials/{last['id']}/rerun", json={"reason": "the subject tapped 'same' by mistake"})
    assert r.status_code == 201
    reopened = api.get(f"/api/v1/sessions/{s['id']}").json()
    assert reopened["status"] == "running" and reopened["ended_at"] is None and reopened["current_slot"] == 1


def test_a_superseded_attempt_no_longer_awaits_responses(api):
    s = make_session(api)
    _, t = current(api, s["id"])
    run(api, t["id"])
    assert api.post(f"/api/v1/trials/{t['id']}/rerun", json={"reason": "spoiled"}).status_code == 201
    old = api.get(f"/api/v1/trials/{t['id']}").json()
    assert old["state"] == "superseded" and old["superseded"] is True
    r = api.get(f"/api/v1/experiments/{s['experiment_id']}/export", params={"format": "signals"})
    assert r.status_code == 200
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        index = list(csv.DictReader(io.StringIO(zf.read("index.csv").decode())))
    row = next(x for x in index if x["trial"] == "1" and x["attempt"] == "1")
    assert row["state"] == "superseded" and row["superseded"] == "true"
