"""Adaptive protocols through the API: each trial's stimulus, its answers, the end of a run."""

from __future__ import annotations

import pytest

from app.protocols import Protocol, adaptive_run
from tests.sessions.helpers import adaptive_protocol, current, judge, make_session, run


def _expected(protocol_doc, session, condition_key, judgements):
    protocol = Protocol.model_validate(protocol_doc)
    answers = [[{"kind": "weight_judgement", "judgement": j}] for j in judgements]
    return adaptive_run(protocol, condition_key, session_seed=session["seed"], trials=answers)


def test_a_staircase_presents_the_procedures_levels_and_skips_what_its_run_leaves(api):
    doc = adaptive_protocol("staircase")
    session = make_session(api, protocol=doc)
    assert session["n_slots"] == 6
    judgements = []
    for n in range(6):
        s, trial = current(api, session["id"])
        if s["status"] == "complete":
            break
        trial = run(api, trial["id"])
        assert trial["state"] == "awaiting_responses"
        expected = _expected(doc, session, trial["condition_key"], judgements).next
        assert trial["stimulus"] == expected.to_dict()
        assert trial["stimulus"]["index"] == trial["repetition"] == n
        # A reference other than the one handed over is refused, naming the field.
        wrong = 0.012 if trial["stimulus"]["level_kg"] != 0.012 else 0.004
        r = api.post(
            f"/api/v1/trials/{trial['id']}/responses",
            json={"kind": "weight_judgement", "reference_kg": wrong, "judgement": "heavier"},
            headers={"Idempotency-Key": f"wrong-{n}"},
        )
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "reference_kg", r.text
        # heavier, heavier, lighter, ...: the box against the reference; two reversals end the run.
        answer = "heavier" if n in (0, 1) else "lighter" if n == 2 else "heavier"
        assert judge(api, trial, answer, f"k-{n}").status_code == 201
        judgements.append(answer)
    s = api.get(f"/api/v1/sessions/{session['id']}").json()
    assert s["status"] == "complete"
    states = [t["state"] for t in s["trials"]]
    assert _expected(doc, session, s["trials"][0]["condition_key"], judgements).finished
    assert states == ["complete"] * len(judgements) + ["skipped"] * (6 - len(judgements))
    assert len(judgements) < 6, "the run should stop on its reversals, before its last slot"
    assert s["slots_complete"] == len(judgements)


def test_a_rendered_trial_runs_two_lifts_and_takes_the_interval_answer(api):
    doc = adaptive_protocol("interleaved")
    session = make_session(api, protocol=doc)
    _, trial = current(api, session["id"])
    trial = run(api, trial["id"])
    stimulus = trial["stimulus"]
    assert stimulus["comparison"] == "rendered" and stimulus["interval"] in (1, 2)
    lifts = trial["provenance"]["lifts"]
    roles = [lift["role"] for lift in lifts]
    assert roles == (["comparison", "standard"] if stimulus["interval"] == 1 else ["standard", "comparison"])
    comparison = lifts[roles.index("comparison")]["mass"]
    standard = lifts[roles.index("standard")]["mass"]
    assert comparison["m1"] == 0.5 and comparison["m2"] == pytest.approx(stimulus["level_kg"])
    assert standard["m1"] == 0.5 and standard["m2"] == 0.03
    assert trial["n_samples"] == sum(lift["n_samples"] for lift in lifts)
    # The standard lift's metrics are the trial's.
    assert trial["metrics"]["peak_load_force"] == pytest.approx(
        lifts[roles.index("standard")]["metrics"]["peak_load_force"]
    )
    # A weight judgement does not fit two lifts; the interval answer does.
    r = api.post(
        f"/api/v1/trials/{trial['id']}/responses",
        json={"kind": "weight_judgement", "reference_kg": 0.01, "judgement": "heavier"},
        headers={"Idempotency-Key": "wj"},
    )
    assert r.status_code == 422 and "interval_judgement" in r.text
    r = judge(api, trial, "second", "ij")
    assert r.status_code == 201, r.text
    done = api.get(f"/api/v1/trials/{trial['id']}").json()
    assert done["state"] == "complete"
    assert [(a["kind"], a["judgement"]) for a in done["responses"]] == [("interval_judgement", "second")]
    s, nxt = current(api, session["id"])
    assert nxt["slot"] == 1 and nxt["stimulus"] is None  # fixed only when it runs


def test_a_rerun_presents_the_same_stimulus(api):
    doc = adaptive_protocol("quest")
    session = make_session(api, protocol=doc)
    _, trial = current(api, session["id"])
    first = run(api, trial["id"])
    r = api.post(f"/api/v1/trials/{first['id']}/rerun", json={"reason": "box dropped"})
    assert r.status_code in (200, 201), r.text
    _, again = current(api, session["id"])
    assert again["id"] != first["id"]
    again = run(api, again["id"])
    assert again["stimulus"] == first["stimulus"]
