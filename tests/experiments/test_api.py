"""Experiments and presets through the JSON API."""

from __future__ import annotations

import json

import pytest

from app.protocols import get_preset


def protocol_doc(**overrides):
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc.update(overrides)
    return doc


def test_presets_listed(api):
    r = api.get("/api/v1/presets")
    assert r.status_code == 200
    by_name = {p["name"]: p for p in r.json()}
    assert set(by_name) >= {"rahman2011-exp1", "rahman2011-exp2"}
    assert by_name["rahman2011-exp1"]["n_conditions"] == 36
    assert by_name["rahman2011-exp2"]["n_conditions"] == 6


def test_create_from_preset_and_get(api):
    r = api.post("/api/v1/experiments", json={"name": "Exp 1", "preset": "rahman2011-exp1"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["status"] == "draft" and body["n_conditions"] == 36 and body["preset"] == "rahman2011-exp1"
    got = api.get(f"/api/v1/experiments/{body['id']}").json()
    assert got["protocol_sha256"] == body["protocol_sha256"]
    assert [e["name"] for e in api.get("/api/v1/experiments").json()] == ["Exp 1"]


def test_create_from_protocol(api):
    doc = protocol_doc(box_sizes=[{"name": "small", "length_cm": 8.6, "width_cm": 6, "height_cm": 5}])
    r = api.post("/api/v1/experiments", json={"name": "Small only", "protocol": doc})
    assert r.status_code == 201, r.text
    assert r.json()["n_conditions"] == 12


@pytest.mark.parametrize(
    "payload, message",
    [
        ({"name": "x"}, "give exactly one of preset or protocol"),
        ({"name": "x", "preset": "nope"}, "preset must be one of"),
        ({"name": "", "preset": "rahman2011-exp1"}, "name must be at least 1 characters"),
        ({"preset": "rahman2011-exp1"}, "name is required"),
        (
            {
                "name": "x",
                "protocol": {
                    "mass_conditions": [{"kind": "constant", "m1": 0, "m2": 0.03}],
                    "box_sizes": [{"name": "s", "length_cm": 1, "width_cm": 1, "height_cm": 1}],
                },
            },
            "m1 must be > 0",
        ),
        (
            {
                "name": "x",
                "protocol": {
                    "mass_conditions": [{"kind": "constant", "m1": 1, "m2": 0.03}],
                    "box_sizes": [{"name": "s", "length_cm": -1, "width_cm": 1, "height_cm": 1}],
                },
            },
            "length_cm must be > 0",
        ),
        ({"name": "x", "preset": "rahman2011-exp1", "extra": 1}, "extra is not a field of this object"),
        ({"name": "x", "preset": "rahman2011-exp1", "seed": -5}, "seed must be >= 0"),
    ],
)
def test_create_rejects_bad_input_naming_field_and_rule(api, payload, message):
    r = api.post("/api/v1/experiments", json=payload)
    assert r.status_code == 422, r.text
    assert message in r.json()["detail"]
    assert api.get("/api/v1/experiments").json() == []  # nothing half-written


def test_duplicate_name_is_409(api):
    assert api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).status_code == 201
    r = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp2"})
    assert r.status_code == 409 and "already exists" in r.json()["detail"]


def test_unknown_ids_are_404(api):
    assert api.get("/api/v1/experiments/999").status_code == 404
    assert api.patch("/api/v1/experiments/999", json={"name": "b"}).status_code == 404
    assert api.delete("/api/v1/experiments/999").status_code == 404
    assert api.get("/api/v1/experiments/abc").status_code == 422


def _subject(api, code="S01"):
    r = api.post("/api/v1/subjects", json={"code": code, "consent": {"by": "test"}})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_patch_and_status_lifecycle(api):
    e = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).json()
    r = api.patch(f"/api/v1/experiments/{e['id']}", json={"description": "pilot", "name": "A2"})
    assert r.status_code == 200 and r.json()["name"] == "A2" and r.json()["description"] == "pilot"
    assert api.patch(f"/api/v1/experiments/{e['id']}", json={"status": "active"}).json()["status"] == "active"
    r = api.patch(f"/api/v1/experiments/{e['id']}", json={"status": "draft"})
    assert r.status_code == 409 and "cannot change from active to draft" in r.json()["detail"]
    assert api.patch(f"/api/v1/experiments/{e['id']}", json={"status": "closed"}).json()["status"] == "closed"
    r = api.post(f"/api/v1/experiments/{e['id']}/sessions", json={"subject_id": _subject(api)})
    assert r.status_code == 409 and "closed" in r.json()["detail"]


def test_protocol_frozen_once_a_session_exists(api):
    e = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).json()
    changed = protocol_doc(repetitions=2)
    assert api.patch(f"/api/v1/experiments/{e['id']}", json={"protocol": changed}).status_code == 200
    assert api.post(f"/api/v1/experiments/{e['id']}/sessions", json={"subject_id": _subject(api)}).status_code == 201
    r = api.patch(f"/api/v1/experiments/{e['id']}", json={"protocol": protocol_doc(repetitions=3)})
    assert r.status_code == 409 and "frozen" in r.json()["detail"]
    assert api.get(f"/api/v1/experiments/{e['id']}").json()["protocol"]["repetitions"] == 2
    # the first session moved the experiment to active
    assert api.get(f"/api/v1/experiments/{e['id']}").json()["status"] == "active"


def test_delete_only_without_sessions(api):
    a = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).json()
    b = api.post("/api/v1/experiments", json={"name": "B", "preset": "rahman2011-exp1"}).json()
    api.post(f"/api/v1/experiments/{b['id']}/sessions", json={"subject_id": _subject(api)})
    assert api.delete(f"/api/v1/experiments/{a['id']}").status_code == 204
    assert api.get(f"/api/v1/experiments/{a['id']}").status_code == 404
    r = api.delete(f"/api/v1/experiments/{b['id']}")
    assert r.status_code == 409


def test_protocol_export_import_round_trip(api):
    e = api.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp2", "seed": 7}).json()
    r = api.get(f"/api/v1/experiments/{e['id']}/protocol")
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    exported = r.json()
    assert exported["order"]["seed"] == 7
    r = api.post("/api/v1/protocols/validate", files={"file": ("p.json", r.content, "application/json")})
    assert r.status_code == 200 and r.json() == exported
    r = api.post("/api/v1/experiments", json={"name": "B", "protocol": exported})
    assert r.json()["protocol_sha256"] == e["protocol_sha256"]
    bad = dict(exported, repetitions=0)
    r = api.post("/api/v1/protocols/validate", files={"file": ("p.json", json.dumps(bad), "application/json")})
    assert r.status_code == 422 and "repetitions must be >= 1" in r.json()["detail"]
    r = api.post("/api/v1/protocols/validate", files={"file": ("p.json", b"{not json", "application/json")})
    assert r.status_code == 422 and "file is not valid JSON" in r.json()["detail"]


def test_requires_authentication(client):
    assert client.get("/api/v1/experiments").status_code == 401
    assert client.post("/api/v1/experiments", json={"name": "A", "preset": "rahman2011-exp1"}).status_code == 401
    assert client.get("/api/v1/presets").status_code == 401


def test_the_rules_read_the_protocol_as_it_is_now_not_as_first_parsed(api, database):
    # protocol_of caches parsed protocols by their SHA-256: a PATCH (allowed before the
    # first session) must be seen at once, never the earlier parse.
    from app.experiments.service import protocol_of

    e = api.post("/api/v1/experiments", json={"name": "Cached", "preset": "rahman2011-exp1"}).json()
    with database.unit_of_work(write=False) as db:
        first = protocol_of(db, e["id"])
        assert protocol_of(db, e["id"]) is first  # parsed once
    assert first.repetitions != 2
    assert (
        api.patch(f"/api/v1/experiments/{e['id']}", json={"protocol": protocol_doc(repetitions=2)}).status_code == 200
    )
    with database.unit_of_work(write=False) as db:
        assert protocol_of(db, e["id"]).repetitions == 2
