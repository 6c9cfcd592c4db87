"""The json export keeps undone answers (with retracted_at); pilot sessions leave the analysis unless asked."""

from __future__ import annotations

import csv
import io
import json

from app.exports import formats
from app.responses import service as responses
from tests.sessions.helpers import answer_all, current, make_session, run


def _export(database, experiment_id, fmt, **kw) -> bytes:
    return b"".join(formats.stream(database, experiment_id, fmt, **kw))


def test_json_export_keeps_undone_answers_with_their_retraction_time(api, database):
    s = make_session(api)
    _, t = current(api, s["id"])
    run(api, t["id"])
    r = api.post(
        f"/api/v1/trials/{t['id']}/responses",
        json={"kind": "maneuverability", "value": -2},
        headers={"Idempotency-Key": "mis-tap"},
    )
    assert r.status_code == 201
    with database.unit_of_work() as db:
        responses.retract_last_answer(db, t["id"], "tablet", key="mis-tap")
    answer_all(api, t["id"])
    doc = json.loads(_export(database, s["experiment_id"], "json"))
    answers = doc["sessions"][0]["trials"][0]["responses"]
    undone = [a for a in answers if a["idempotency_key"] == "mis-tap"]
    assert len(undone) == 1 and undone[0]["retracted_at"] is not None and undone[0]["value"] == -2
    assert all(a["retracted_at"] is None for a in answers if a["idempotency_key"] != "mis-tap")
    # the analysis still sees only the answer that stands
    long = list(csv.DictReader(io.StringIO(_export(database, s["experiment_id"], "long").decode())))
    assert [row["value"] for row in long if row["measure"] == "maneuverability"] == ["2"]


def _run_all(api, session_id):
    while True:
        state, t = current(api, session_id)
        if t is None or state["status"] == "complete":
            return
        run(api, t["id"])
        answer_all(api, t["id"], key_prefix=f"s{session_id}")


def test_a_pilot_session_is_counted_and_left_out_unless_included(api, database):
    s = make_session(api)
    _run_all(api, s["id"])
    pilot_subject = api.post("/api/v1/subjects", json={"code": "P01", "consent": {"by": "RA"}}).json()
    r = api.post(
        f"/api/v1/experiments/{s['experiment_id']}/sessions", json={"subject_id": pilot_subject["id"], "pilot": True}
    )
    assert r.status_code == 201 and r.json()["pilot"] is True
    _run_all(api, r.json()["id"])
    eid = s["experiment_id"]

    default = api.get(f"/api/v1/experiments/{eid}/analysis").json()
    assert default["n_subjects"] == 1 and default["experiment"]["pilot_sessions"] == 1
    included = api.get(f"/api/v1/experiments/{eid}/analysis", params={"include_pilots": "true"}).json()
    assert included["n_subjects"] == 2

    report = api.get(f"/experiments/{eid}/report")
    assert report.status_code == 200 and "1 pilot session was left out" in report.text
    report = api.get(f"/experiments/{eid}/report", params={"include_pilots": "true"})
    assert "1 pilot session is included" in report.text

    subjects = {row["subject"] for row in csv.DictReader(io.StringIO(_export(database, eid, "long").decode()))}
    assert subjects == {"S01"}
    long = _export(database, eid, "long", include_pilots=True).decode()
    assert {row["subject"] for row in csv.DictReader(io.StringIO(long))} == {"S01", "P01"}
    doc = json.loads(_export(database, eid, "json"))
    assert {x["subject"]: x["pilot"] for x in doc["sessions"]} == {"S01": False, "P01": True}
