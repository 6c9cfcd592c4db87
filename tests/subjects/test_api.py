"""Subjects through the JSON API."""

from __future__ import annotations

import pytest
from sqlalchemy.exc import IntegrityError

from app.subjects.models import Subject


def test_register_list_edit_consent(api):
    r = api.post("/api/v1/subjects", json={"code": "S01", "age": 24, "sex": "female", "handedness": "right"})
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["consent_at"] is None
    r = api.patch(f"/api/v1/subjects/{s['id']}", json={"consent": {"by": "dr. lab"}, "notes": "tall"})
    assert r.status_code == 200
    assert r.json()["consent_by"] == "dr. lab" and r.json()["consent_at"] is not None and r.json()["notes"] == "tall"
    assert api.get(f"/api/v1/subjects/{s['id']}").json()["age"] == 24
    api.post("/api/v1/subjects", json={"code": "A02"})
    assert [x["code"] for x in api.get("/api/v1/subjects").json()] == ["A02", "S01"]


@pytest.mark.parametrize(
    "payload, message",
    [
        ({"code": ""}, "code must match"),
        ({"code": "has space"}, "code must match"),
        ({"code": "S1", "age": -1}, "age must be >= 0"),
        ({"code": "S1", "age": 300}, "age must be <= 120"),
        ({"code": "S1", "age": "old"}, "age must be an integer"),
        ({"code": "S1", "sex": "x"}, "sex must be one of"),
        ({"code": "S1", "name": "Alice"}, "name is not a field of this object"),
        ({}, "code is required"),
    ],
)
def test_bad_subjects_rejected(api, payload, message):
    r = api.post("/api/v1/subjects", json=payload)
    assert r.status_code == 422
    assert message in r.json()["detail"]
    assert api.get("/api/v1/subjects").json() == []


def test_duplicate_code_and_unknown_ids(api):
    a = api.post("/api/v1/subjects", json={"code": "S01"}).json()
    b = api.post("/api/v1/subjects", json={"code": "S02"}).json()
    assert api.post("/api/v1/subjects", json={"code": "S01"}).status_code == 409
    r = api.patch(f"/api/v1/subjects/{b['id']}", json={"code": "S01"})
    assert r.status_code == 409
    assert api.get(f"/api/v1/subjects/{a['id']}").json()["code"] == "S01"
    assert api.get("/api/v1/subjects/4242").status_code == 404
    assert api.patch("/api/v1/subjects/4242", json={"age": 3}).status_code == 404


def test_codes_are_unique_ignoring_case(api, database):
    first = api.post("/api/v1/subjects", json={"code": "S01"}).json()
    r = api.post("/api/v1/subjects", json={"code": "s01"})
    assert r.status_code == 409 and "'S01' exists" in r.json()["detail"]
    other = api.post("/api/v1/subjects", json={"code": "S02"}).json()
    assert api.patch(f"/api/v1/subjects/{other['id']}", json={"code": "s01"}).status_code == 409
    # a subject may change the case of its own code
    assert api.patch(f"/api/v1/subjects/{first['id']}", json={"code": "s01"}).status_code == 200
    # the database refuses it too, whatever writes (the index on lower(code), both backends)
    db = database.session(write=True)
    try:
        db.add(Subject(code="s02", notes=""))
        try:
            db.flush()
            raised = False
        except IntegrityError:
            raised = True
        assert raised
    finally:
        db.rollback()
        db.close()
