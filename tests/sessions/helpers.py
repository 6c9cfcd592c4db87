"""Small builders for session tests."""

from __future__ import annotations

from app.protocols import get_preset
from tests.conftest import wait_for_trial


def small_protocol(**overrides):
    """Two mass sets × one box, maneuverability + series: quick sessions of 2 trials."""
    doc = get_preset("rahman2011-exp1").model_dump(mode="json")
    doc["mass_conditions"] = doc["mass_conditions"][:2]
    doc["box_sizes"] = doc["box_sizes"][:1]
    doc.update(overrides)
    return doc


def make_session(api, *, protocol=None, preset=None, code="S01", name="E"):
    body = {"name": name, "preset": preset} if preset else {"name": name, "protocol": protocol or small_protocol()}
    e = api.post("/api/v1/experiments", json=body)
    assert e.status_code == 201, e.text
    s = api.post("/api/v1/subjects", json={"code": code, "consent": {"by": "test"}})
    assert s.status_code == 201, s.text
    r = api.post(f"/api/v1/experiments/{e.json()['id']}/sessions", json={"subject_id": s.json()["id"]})
    assert r.status_code == 201, r.text
    return r.json()


def current(api, session_id):
    s = api.get(f"/api/v1/sessions/{session_id}").json()
    live = [t for t in s["trials"] if t["slot"] == s["current_slot"] and not t["superseded"]]
    return s, (live[-1] if live else None)


def run(api, trial_id):
    r = api.post(f"/api/v1/trials/{trial_id}/run")
    assert r.status_code == 202, r.text
    assert r.json()["state"] == "running"
    return wait_for_trial(api, trial_id)


def answer_all(api, trial_id, key_prefix="k"):
    """Answer maneuverability 2, then 'lighter' down the series until it ends below the range."""
    n = 0
    r = api.post(
        f"/api/v1/trials/{trial_id}/responses",
        json={"kind": "maneuverability", "value": 2},
        headers={"Idempotency-Key": f"{key_prefix}-{trial_id}-m"},
    )
    assert r.status_code == 201, r.text
    for ref in [0.1, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01]:
        r = api.post(
            f"/api/v1/trials/{trial_id}/responses",
            json={"kind": "weight_judgement", "reference_kg": ref, "judgement": "lighter"},
            headers={"Idempotency-Key": f"{key_prefix}-{trial_id}-{n}"},
        )
        assert r.status_code == 201, r.text
        n += 1
