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


_BOX = {"name": "medium", "length_cm": 12.0, "width_cm": 8.0, "height_cm": 6.0}
REFERENCES_KG = [0.004, 0.006, 0.008, 0.010, 0.012]


def adaptive_protocol(procedure: str, *, masses: int = 1, duration_s: float = 0.5, **instrument) -> dict:
    """A small adaptive protocol: ``masses`` mass sets × one box with one of the four procedures.

    ``staircase``: one 1-up/1-down track on five reference weights (6 trials at most, 2
    reversals); ``interleaved``: two tracks (25 % / 75 %) on rendered comparisons (4 trials
    each); ``quest``: QUEST+ over rendered comparisons (5 trials); ``limits``: two series
    over the reference weights (10 trials at most).
    """
    references = {"kind": "reference", "references_kg": REFERENCES_KG}
    rendered = {"kind": "rendered", "min_kg": 0.005, "max_kg": 0.1, "m1": 0.5}
    if procedure == "staircase":
        track = {"name": "main", "start_kg": 0.008, "step_up": 1, "step_down": 1, "max_trials": 6}
        track.update(max_reversals=2, threshold_reversals=2)
        ins = {"staircase": {"comparison": references, "tracks": [track]}}
    elif procedure == "interleaved":
        tracks = [
            {"name": "p25", "start_kg": 0.045, "step_up": 0.1, "step_down": 0.3, "max_trials": 4},
            {"name": "p75", "start_kg": 0.02, "step_up": 0.3, "step_down": 0.1, "max_trials": 4},
        ]
        for t in tracks:
            t["threshold_reversals"] = 1
        ins = {"staircase": {"comparison": rendered, "scale": "log", "tracks": tracks}}
    elif procedure == "quest":
        ins = {
            "quest": {
                "comparison": rendered,
                "pse": {"min_kg": 0.01, "max_kg": 0.08, "points": 15},
                "jnd": {"min_kg": 0.001, "max_kg": 0.02, "points": 8},
                "stimulus_points": 15,
                "max_trials": 5,
                "min_trials": 1,
            }
        }
    elif procedure == "limits":
        ins = {"method_of_limits": {"comparison": references, "series": 2}}
    else:
        raise ValueError(procedure)
    name = next(iter(ins))
    ins[name].update(instrument)
    return {
        "mass_conditions": [{"kind": "constant", "m1": 0.5 + 0.5 * i, "m2": 0.03} for i in range(masses)],
        "box_sizes": [_BOX],
        "trial_duration_s": duration_s,
        "instruments": ins,
        "order": {"method": "random", "seed": 7},
    }


def judge(api, trial, answer: str, key: str):
    """Answer an adaptive trial's comparison: ``answer`` is "heavier"/"lighter" (the box against
    the reference) or "first"/"second" (two rendered lifts)."""
    stimulus = trial["stimulus"]
    if stimulus["comparison"] == "rendered":
        body = {"kind": "interval_judgement", "heavier": answer}
    else:
        body = {"kind": "weight_judgement", "reference_kg": stimulus["level_kg"], "judgement": answer}
    return api.post(f"/api/v1/trials/{trial['id']}/responses", json=body, headers={"Idempotency-Key": key})
