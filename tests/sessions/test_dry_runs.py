"""Virtual dry runs of adaptive protocols: the API's 202 and poll, the observer's answers, the fit."""

from __future__ import annotations

import time

import pytest

from app.dryruns.service import dry_run_session
from app.protocols import Protocol
from tests.sessions.helpers import adaptive_protocol, make_session


@pytest.mark.parametrize("procedure", ["staircase", "interleaved", "quest", "limits"])
def test_a_virtual_subject_runs_each_adaptive_procedure_to_its_end(api, database, procedure):
    doc = adaptive_protocol(procedure)
    session = make_session(api, protocol=doc)
    dry_run_session(database, session["id"])
    done = api.get(f"/api/v1/sessions/{session['id']}").json()
    assert done["status"] == "complete"
    ran = [t for t in done["trials"] if t["state"] == "complete"]
    assert ran and all(t["stimulus"] is not None for t in ran)
    assert all(t["state"] in ("complete", "skipped") for t in done["trials"])
    # Every answer is the comparison the stimulus asks for.
    first = api.get(f"/api/v1/trials/{ran[0]['id']}").json()
    kinds = [r["kind"] for r in first["responses"]]
    rendered = Protocol.model_validate(doc).instruments.adaptive.comparison.kind == "rendered"
    assert kinds == ["interval_judgement" if rendered else "weight_judgement"]


def test_post_dry_runs_is_202_with_a_poll_url_that_reports_completion(api):
    session = make_session(api, protocol=adaptive_protocol("staircase"))
    experiment_id = session["experiment_id"]
    r = api.post(f"/api/v1/experiments/{experiment_id}/dry-runs", json={"subjects": 2})
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["total"] == 2 and r.headers["location"] == body["poll"]
    deadline = time.monotonic() + 120
    while not body["complete"]:
        assert time.monotonic() < deadline, body
        time.sleep(0.2)
        body = api.get(body["poll"]).json()
    assert [s["status"] for s in body["sessions"]] == ["complete", "complete"]
    assert all(s["slots_complete"] >= 2 for s in body["sessions"])
    # The person's session is not a dry run.
    assert session["id"] not in [
        s["id"] for s in api.get(f"/api/v1/experiments/{experiment_id}/dry-runs").json()["sessions"]
    ]


@pytest.mark.parametrize("body", [{"subjects": 0}, {"subjects": 51}, {"subjects": "ten"}, {}])
def test_a_bad_subject_count_is_a_422_naming_the_field_and_creates_nothing(api, body):
    session = make_session(api, protocol=adaptive_protocol("staircase"))
    r = api.post(f"/api/v1/experiments/{session['experiment_id']}/dry-runs", json=body)
    if body == {}:
        assert r.status_code == 202  # one subject by default
        return
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "subjects", r.text
    sessions = api.get(f"/api/v1/experiments/{session['experiment_id']}/sessions").json()
    assert len(sessions) == 1


def test_an_unknown_poll_session_is_a_422(api):
    session = make_session(api, protocol=adaptive_protocol("staircase"))
    r = api.get(f"/api/v1/experiments/{session['experiment_id']}/dry-runs?sessions={session['id']}")
    assert r.status_code == 422 and "sessions" in r.json()["errors"][0]["field"]
    r = api.get(f"/api/v1/experiments/{session['experiment_id']}/dry-runs?sessions=1,x")
    assert r.status_code == 422
