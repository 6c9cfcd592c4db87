"""Re-running the trial that finished an adaptive run: the run reopens and presents that trial's level again."""

from __future__ import annotations

from sqlalchemy import select

from app.audit.models import AuditEvent
from app.protocols import Protocol, adaptive_run
from tests.sessions.helpers import adaptive_protocol, current, judge, make_session, run
from tests.web.conftest import PASSWORD


def _replay(doc, session, condition_key, answers):
    return adaptive_run(Protocol.model_validate(doc), condition_key, session_seed=session["seed"], trials=answers)


def _answer_body(trial, answer):
    if trial["stimulus"]["comparison"] == "rendered":
        return {"kind": "interval_judgement", "heavier": answer}
    return {"kind": "weight_judgement", "reference_kg": trial["stimulus"]["level_kg"], "judgement": answer}


def _run_to_the_end(api, session_id, answers_of):
    """Run and answer trials until the session is complete; returns the completed trials and answers."""
    done, answers = [], []
    while True:
        s, trial = current(api, session_id)
        if s["status"] == "complete":
            return s, done, answers
        trial = run(api, trial["id"])
        answer = answers_of(len(done), trial)
        assert judge(api, trial, answer, f"k-{trial['id']}").status_code == 201
        done.append(trial)
        answers.append([_answer_body(trial, answer)])


def _runner_page(client, session_id):
    """The runner page, signed in as the API token's user (alice)."""
    r = client.post("/login", data={"username": "alice", "password": PASSWORD}, follow_redirects=False)
    assert r.status_code == 303, r.text
    return client.get(f"/sessions/{session_id}").text


def _states(session):
    return [t["state"] for t in session["trials"] if not t["superseded"]]


def test_re_running_the_trial_that_finished_a_staircase_reopens_its_skipped_slots(api, database):
    doc = adaptive_protocol("staircase")  # one track, 6 slots, stops at its 2nd reversal
    session = make_session(api, protocol=doc)
    # heavier, heavier, lighter (1st reversal), heavier (2nd): the run ends after 4 trials
    script = ["heavier", "heavier", "lighter", "heavier"]
    s, done, answers = _run_to_the_end(api, session["id"], lambda n, _: script[n])
    assert _states(s) == ["complete"] * 4 + ["skipped"] * 2
    last = done[-1]
    # The runner offers the re-run of the last trial of the finished session.
    page = _runner_page(api, session["id"])
    assert 'id="rerun-complete-form"' in page and f'data-trial-id="{last["id"]}"' in page

    r = api.post(f"/api/v1/trials/{last['id']}/rerun", json={"reason": "mis-tap on 'heavier'"})
    assert r.status_code == 201, r.text
    reopened = api.get(f"/api/v1/sessions/{session['id']}").json()
    assert reopened["status"] == "running" and reopened["current_slot"] == last["slot"]
    assert _states(reopened) == ["complete"] * 3 + ["pending"] * 3  # the new attempt and the two un-skipped
    # The replay without the superseded trial presents its level again.
    again = run(api, r.json()["id"])
    assert (
        again["stimulus"]
        == last["stimulus"]
        == _replay(doc, session, last["condition_key"], answers[:3]).next.to_dict()
    )
    # Answered otherwise, the run goes on into the slots its first finish had skipped.
    assert judge(api, again, "lighter", "again").status_code == 201
    s, nxt = current(api, session["id"])
    assert s["status"] == "running" and nxt["slot"] == last["slot"] + 1
    nxt = run(api, nxt["id"])
    expected = _replay(doc, session, last["condition_key"], [*answers[:3], [_answer_body(again, "lighter")]])
    assert nxt["stimulus"] == expected.next.to_dict()
    # The audit trail names both moves of the skipped slots.
    with database.unit_of_work(write=False) as db:
        moves = db.execute(
            select(AuditEvent.action, AuditEvent.after)
            .where(AuditEvent.action.in_(("trial.skip", "trial.unskip")))
            .order_by(AuditEvent.id)
        ).all()
    assert [(action, after["slots"]) for action, after in moves] == [("trial.skip", [4, 5]), ("trial.unskip", [4, 5])]


def test_re_running_the_trial_that_finished_quest_reopens_the_run(api):
    doc = adaptive_protocol("quest", min_trials=2, max_trials=5, target_sd_kg=0.09)  # stops after 2 trials
    session = make_session(api, protocol=doc)
    s, done, answers = _run_to_the_end(api, session["id"], lambda n, _: "first")
    assert _states(s) == ["complete"] * 2 + ["skipped"] * 3
    last = done[-1]
    assert api.post(f"/api/v1/trials/{last['id']}/rerun", json={"reason": "the subject sneezed"}).status_code == 201
    _, new = current(api, session["id"])
    assert new["slot"] == last["slot"] and new["attempt"] == 2
    again = run(api, new["id"])
    assert (
        again["stimulus"]
        == last["stimulus"]
        == _replay(doc, session, last["condition_key"], answers[:1]).next.to_dict()
    )
    reopened = api.get(f"/api/v1/sessions/{session['id']}").json()
    assert [t["state"] for t in reopened["trials"] if t["slot"] > last["slot"]] == ["pending"] * 3
    # The same answer finishes it again: the slots are skipped again and the session ends.
    assert judge(api, again, "first", "again").status_code == 201
    s = api.get(f"/api/v1/sessions/{session['id']}").json()
    assert s["status"] == "complete" and _states(s) == ["complete"] * 2 + ["skipped"] * 3


def test_an_earlier_trial_of_a_finished_run_is_still_refused(api):
    doc = adaptive_protocol("staircase")
    session = make_session(api, protocol=doc)
    script = ["heavier", "heavier", "lighter", "heavier"]
    _, done, _ = _run_to_the_end(api, session["id"], lambda n, _: script[n])
    r = api.post(f"/api/v1/trials/{done[-2]['id']}/rerun", json={"reason": "late"})
    assert r.status_code == 409 and "latest completed trial" in r.json()["detail"]
