"""Answers through the tablet: idempotent, the stop rule, undo (retract) and its key semantics."""

from __future__ import annotations

from sqlalchemy import func, select

from app.audit.models import AuditEvent
from app.responses.models import Response
from tests.sessions.helpers import current, small_protocol
from tests.tablet.helpers import paired_tablet, started_session


def _count(database, **where) -> int:
    with database.unit_of_work(write=False) as db:
        stmt = select(func.count()).select_from(Response)
        for name, value in where.items():
            stmt = stmt.where(getattr(Response, name) == value)
        return db.scalar(stmt)


def test_same_key_stores_one_answer(app, api, database):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    body = {"trial_id": t["id"], "kind": "maneuverability", "value": 2}
    first = tablet.answer(body, key="tap-1")
    again = tablet.answer(body, key="tap-1")
    assert first.status_code == 201 and again.status_code == 200
    assert again.headers["Idempotent-Replayed"] == "true" and again.json()["replayed"] is True
    assert _count(database) == 1
    assert tablet.answer({**body, "value": 1}, key="tap-1").status_code == 422
    stored = api.get(f"/api/v1/trials/{t['id']}").json()["responses"]
    assert [(r["kind"], r["value"], r["idempotency_key"]) for r in stored] == [("maneuverability", 2.0, "tap-1")]
    # The ack carries the next screen: the first reference, by label only.
    state = first.json()["state"]
    assert state["prompts"][0]["reference_label"] == "A" and "reference_kg" not in state["prompts"][0]


def test_label_becomes_the_reference_mass_and_the_series_stops(app, api, database):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    tid = t["id"]
    assert tablet.answer({"trial_id": tid, "kind": "maneuverability", "value": -1}).status_code == 201
    assert (
        tablet.answer(
            {"trial_id": tid, "kind": "weight_judgement", "reference_label": "A", "judgement": "lighter"}
        ).status_code
        == 201
    )
    wrong = tablet.answer({"trial_id": tid, "kind": "weight_judgement", "reference_label": "D", "judgement": "same"})
    assert wrong.status_code == 422 and "label B" in wrong.json()["detail"] and "0.0" not in wrong.json()["detail"]
    assert (
        tablet.answer(
            {"trial_id": tid, "kind": "weight_judgement", "reference_label": "Z", "judgement": "same"}
        ).status_code
        == 422
    )
    last = tablet.answer({"trial_id": tid, "kind": "weight_judgement", "reference_label": "B", "judgement": "heavier"})
    assert last.status_code == 201
    stored = api.get(f"/api/v1/trials/{tid}").json()
    assert stored["state"] == "complete"
    assert [r["reference_kg"] for r in stored["responses"] if r["kind"] == "weight_judgement"] == [0.1, 0.09]
    state = last.json()["state"]
    assert state["screen"] == "waiting" and state["trial"]["number"] == 2 and state["trial"]["state"] == "pending"
    # The trial is closed: no more answers, no undo.
    late = tablet.answer({"trial_id": tid, "kind": "weight_judgement", "reference_label": "C", "judgement": "same"})
    assert late.status_code == 409
    assert tablet.undo(tid, stored["responses"][-1]["idempotency_key"]).status_code == 409


def test_answer_values_are_checked_like_the_api(app, api):
    s, t = started_session(api)
    tablet = paired_tablet(app, api, s["id"])
    for body in (
        {"kind": "maneuverability", "value": 3},
        {"kind": "maneuverability"},
        {"kind": "performance", "criterion": "safety", "value": 1},
        {"kind": "weight_judgement", "reference_label": "A"},
        {"kind": "maneuverability", "value": 1, "condition": "x"},
    ):
        r = tablet.answer({"trial_id": t["id"], **body})
        assert r.status_code == 422, (body, r.text)
    assert (
        tablet.client.post(
            "/tablet/api/answers",
            json={"trial_id": t["id"], "kind": "maneuverability", "value": 1},
            headers={"X-CSRF-Token": tablet.csrf},
        ).status_code
        == 422
    )  # no Idempotency-Key


def test_answer_while_no_trial_is_open_is_a_conflict(app, api):
    from tests.sessions.helpers import make_session

    s = make_session(api)
    _, t = current(api, s["id"])
    tablet = paired_tablet(app, api, s["id"])
    assert tablet.answer({"trial_id": t["id"], "kind": "maneuverability", "value": 1}).status_code == 409


def test_undo_retracts_the_last_answer_and_is_safe_to_retry(app, api, database):
    s, t = started_session(
        api,
        protocol=small_protocol(
            instruments={"maneuverability": True, "performance": {"criteria": ["motion", "safety"]}}
        ),
    )
    tablet = paired_tablet(app, api, s["id"])
    tid = t["id"]
    assert tablet.undo(tid, "nothing-yet").status_code == 404
    tablet.answer({"trial_id": tid, "kind": "maneuverability", "value": 2}, key="k-m")
    tablet.answer({"trial_id": tid, "kind": "performance", "criterion": "motion", "value": 3}, key="k-motion")
    state = tablet.state()
    assert state["prompts"][0]["criterion"] == "safety"
    assert state["undo"]["key"] == "k-motion" and state["undo"]["prompts"][0]["criterion"] == "motion"
    # Only the latest answer can be undone.
    assert tablet.undo(tid, "k-m").status_code == 409
    r = tablet.undo(tid, "k-motion")
    assert r.status_code == 200 and r.json()["retracted"] is True
    state = r.json()["state"]
    assert [p["criterion"] for p in state["prompts"]] == ["motion", "safety"] and state["undo"]["key"] == "k-m"
    # A retry of the same undo changes nothing more.
    assert tablet.undo(tid, "k-motion").status_code == 200
    assert tablet.state()["undo"]["key"] == "k-m"
    # The retracted key replayed returns the retracted row; it is never stored again...
    replay = tablet.answer({"trial_id": tid, "kind": "performance", "criterion": "motion", "value": 3}, key="k-motion")
    assert replay.status_code == 200 and replay.json() == {**replay.json(), "replayed": True, "retracted": True}
    assert tablet.state()["prompts"][0]["criterion"] == "motion"
    # ...a new tap has a new key.
    assert (
        tablet.answer(
            {"trial_id": tid, "kind": "performance", "criterion": "motion", "value": -1}, key="k-motion-2"
        ).status_code
        == 201
    )
    assert _count(database, trial_id=tid) == 3 and _count(database, idempotency_key="k-motion") == 1
    live = api.get(f"/api/v1/trials/{tid}").json()["responses"]
    assert [(r["criterion"], r["value"]) for r in live] == [(None, 2.0), ("motion", -1.0)]
    with database.unit_of_work(write=False) as db:
        events = db.scalars(select(AuditEvent).where(AuditEvent.action == "response.retract")).all()
        assert len(events) == 1 and events[0].actor == f"subject-session:{s['id']}"


def test_retract_last_answer_without_a_key(api, database):
    from app.errors import Conflict
    from app.responses.service import retract_last_answer

    s, t = started_session(api)
    api.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": 1},
        headers={"Idempotency-Key": "e-1"},
    )
    with database.unit_of_work() as db:
        assert retract_last_answer(db, t["id"], "alice").idempotency_key == "e-1"
    with database.unit_of_work() as db:
        try:
            retract_last_answer(db, t["id"], "alice")
        except Conflict as exc:
            assert "no answer to undo" in exc.message
        else:
            raise AssertionError("expected a Conflict")
