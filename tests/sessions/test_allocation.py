"""Counterbalancing over real subjects: rows survive dry runs, pilots and dropouts; consent gates a session."""

from __future__ import annotations

import pytest
from sqlalchemy import select

from app.audit.models import AuditEvent
from app.sessions.allocation import allocation, next_row
from tests.sessions.helpers import small_protocol

# Three conditions in a cyclic Latin square: three rows.
LATIN3 = small_protocol(
    order={"method": "latin_square", "seed": 7},
    mass_conditions=[
        {"kind": "constant", "m1": m1, "m2": 0.03, "label": f"m{i}"} for i, m1 in enumerate((0.5, 1.0, 1.5))
    ],
)


@pytest.fixture
def experiment(api):
    r = api.post("/api/v1/experiments", json={"name": "Latin", "protocol": LATIN3})
    assert r.status_code == 201, r.text
    return r.json()


def subject(api, code, *, consent=True):
    body = {"code": code, **({"consent": {"by": "RA"}} if consent else {})}
    r = api.post("/api/v1/subjects", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def enrol(api, experiment, code, *, operator="person", pilot=False, status=201):
    r = api.post(
        f"/api/v1/experiments/{experiment['id']}/sessions",
        json={"subject_id": subject(api, code), "operator": operator, "pilot": pilot},
    )
    assert r.status_code == status, r.text
    return r.json()


def square_row(session):
    return session["schedule"]["latin_row"]


def test_dry_runs_and_pilots_neither_take_nor_shift_a_row(api, experiment):
    dry = enrol(api, experiment, "V1", operator="virtual")
    pilot = enrol(api, experiment, "P1", pilot=True)
    # both rehearse the row the first real subject will get, and hold none
    assert (dry["allocation_row"], pilot["allocation_row"]) == (None, None)
    assert square_row(dry) == square_row(pilot) == 0 and pilot["pilot"] is True
    real = [enrol(api, experiment, f"S{n}") for n in (1, 2, 3)]
    assert [s["allocation_row"] for s in real] == [0, 1, 2]
    assert [square_row(s) for s in real] == [0, 1, 2]
    # each real subject's first trial differs: the three rows of the cyclic square
    assert len({s["trials"][0]["condition_key"] for s in real}) == 3


def test_an_abandoned_row_goes_to_the_next_enrolment(api, experiment):
    s1, s2 = enrol(api, experiment, "S1"), enrol(api, experiment, "S2")
    r = api.post(f"/api/v1/sessions/{s2['id']}/abandon", json={"reason": "felt unwell"})
    assert r.status_code == 200
    s3 = enrol(api, experiment, "S3")
    s4 = enrol(api, experiment, "S4")
    s5 = enrol(api, experiment, "S5")
    assert [s["allocation_row"] for s in (s1, s2, s3, s4, s5)] == [0, 1, 1, 2, 0]
    # the abandoned session keeps its schedule and hash: the record of what it ran
    kept = api.get(f"/api/v1/sessions/{s2['id']}").json()
    assert kept["schedule_sha256"] == s2["schedule_sha256"] and kept["allocation_row"] == 1


def test_the_experiment_page_shows_rows_filled_open_and_refilled(api, client, experiment):
    enrol(api, experiment, "V1", operator="virtual")
    enrol(api, experiment, "P1", pilot=True)
    enrol(api, experiment, "S1")
    s2 = enrol(api, experiment, "S2")
    api.post(f"/api/v1/sessions/{s2['id']}/abandon", json={"reason": "dropped out"})
    enrol(api, experiment, "S3")
    page = api.get(f"/experiments/{experiment['id']}")
    assert page.status_code == 200
    html = page.text
    assert 'id="allocation"' in html
    assert "2 of 3 rows filled" in html and "1 refilled" in html
    assert 'data-row="3" data-state="open"' in html
    assert 'data-row="2" data-state="refilled"' in html
    assert "S3" in html and "next enrolment takes row 3" in html
    assert "1 pilot" in html and "1 dry run" in html


def test_allocation_rules_without_the_database():
    assert next_row(3, []) == 0
    assert next_row(3, [(0, "complete"), (1, "abandoned"), (2, "running")]) == 1
    assert next_row(2, [(0, "complete"), (1, "complete")]) == 0  # a new cycle
    a = allocation(
        2,
        [
            (1, "S1", "person", False, 0, "complete"),
            (2, "S2", "person", False, 1, "abandoned"),
            (3, "S3", "person", False, 1, "running"),
            (4, "P1", "person", True, None, "complete"),
        ],
    )
    assert (a.cycle, a.filled, a.refilled, a.open_rows, a.pilots) == (2, 0, 1, [0, 1], 1)


def test_consent_gates_a_person_session(api, experiment):
    sid = subject(api, "S9", consent=False)
    r = api.post(f"/api/v1/experiments/{experiment['id']}/sessions", json={"subject_id": sid})
    assert r.status_code == 409
    body = r.json()
    assert body["errors"][0]["field"] == "subject_id" and "no recorded consent" in body["detail"]
    assert api.get(f"/api/v1/experiments/{experiment['id']}/sessions").json() == []  # nothing half-written
    # with consent recorded it starts
    api.patch(f"/api/v1/subjects/{sid}", json={"consent": {"by": "RA"}})
    r = api.post(f"/api/v1/experiments/{experiment['id']}/sessions", json={"subject_id": sid})
    assert r.status_code == 201 and r.json()["consent_waived"] is False


def test_a_protocol_may_waive_consent_and_the_waiver_is_recorded(api, database):
    r = api.post("/api/v1/experiments", json={"name": "Waived", "protocol": {**LATIN3, "consent_required": False}})
    assert r.status_code == 201, r.text
    assert r.json()["protocol"]["consent_required"] is False
    sid = subject(api, "S9", consent=False)
    r = api.post(f"/api/v1/experiments/{r.json()['id']}/sessions", json={"subject_id": sid})
    assert r.status_code == 201 and r.json()["consent_waived"] is True
    session_id = r.json()["id"]
    with database.unit_of_work(write=False) as db:
        event = db.scalars(
            select(AuditEvent).where(AuditEvent.action == "session.create", AuditEvent.entity_id == str(session_id))
        ).one()
    assert event.after["consent_waived"] is True and event.after["consent_at"] is None


def test_a_protocol_that_requires_consent_keeps_its_hash(api, experiment):
    # consent_required: true is left out of the canonical JSON, so older protocols keep their hash
    assert "consent_required" not in experiment["protocol"]


def test_a_virtual_subject_never_runs_a_person_session(api, experiment):
    dry = enrol(api, experiment, "V1", operator="virtual")
    other = api.post("/api/v1/experiments", json={"name": "Other", "protocol": LATIN3}).json()
    r = api.post(f"/api/v1/experiments/{other['id']}/sessions", json={"subject_id": dry["subject_id"]})
    assert r.status_code == 409 and "virtual subject" in r.json()["detail"]
